//! The IPC side of the loop: the plant's iceoryx2 ports, or nothing offline.

use qrm_protocol::params::{ParamRequest, ParamResponse};
use qrm_protocol::ports::PlantPorts;
use qrm_protocol::wire::{DamperCommand, LatencySnapshot, RoadCommand, SensorSample};

/// What the loop publishes and takes.
pub trait Transport {
    /// Publishes a sample and rings `tick`; false if the transport refused it.
    fn publish_sample(&self, s: &SensorSample) -> bool;
    /// Readies the next sample's publication while an answer is in flight
    /// (nothing to do for most transports).
    fn prepare_next_sample(&self) {}
    /// The next queued road command and its publisher's id, if any.
    fn take_road(&self) -> Option<(RoadCommand, u128)>;
    /// The next queued damper command and its publisher's id, if any.
    fn take_damper(&self) -> Option<(DamperCommand, u128)>;
    /// Publishes a stats snapshot.
    fn publish_stats(&self, s: &LatencySnapshot);
    /// Publishers on `cmd/road`.
    fn road_publishers(&self) -> usize;
    /// Publishers on `cmd/damper`.
    fn damper_publishers(&self) -> usize;
    /// The process of command publisher `origin`, if it is alive.
    fn publisher_pid(&self, origin: u128) -> Option<u32>;
    /// Command publisher `origin` is still connected to its service. Asked
    /// only of a relay's publisher (a link drops and remakes its publishers
    /// in a process that lives on); it may allocate.
    fn publisher_connected(&self, _origin: u128) -> bool {
        true
    }
    /// Every publisher on the command service of `source` is a relay
    /// (`qrm link`): cold, asked once before the run.
    fn relays_only(&self, _source: crate::words::SourceKind) -> bool {
        false
    }
    /// Command publisher `origin` is a relay (`qrm link`) for a client on
    /// another host (cold: looked up when the owner changes).
    fn publisher_relayed(&self, _origin: u128) -> bool {
        false
    }
    /// A live-tuning request waits on `params` (a transport without the
    /// service never has one).
    fn param_request_waiting(&self) -> bool {
        false
    }
    /// Answers the oldest waiting request with what `answer` makes of it;
    /// false: none was waiting.
    fn serve_param_request(&self, _answer: &mut dyn FnMut(&ParamRequest) -> ParamResponse) -> bool {
        false
    }
}

impl Transport for PlantPorts {
    #[inline]
    fn publish_sample(&self, s: &SensorSample) -> bool {
        let ok = self.send_sample(s);
        let _ = self.tick.notify();
        ok
    }
    #[inline]
    fn prepare_next_sample(&self) {
        self.loan_next_sample();
    }
    #[inline]
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        self.road
            .receive()
            .ok()
            .flatten()
            .map(|s| (*s.payload(), s.origin().value()))
    }
    #[inline]
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        self.damper
            .receive()
            .ok()
            .flatten()
            .map(|s| (*s.payload(), s.origin().value()))
    }
    fn publish_stats(&self, s: &LatencySnapshot) {
        let _ = self.stats.send_copy(*s);
    }
    fn road_publishers(&self) -> usize {
        PlantPorts::road_publishers(self)
    }
    fn damper_publishers(&self) -> usize {
        PlantPorts::damper_publishers(self)
    }
    fn publisher_pid(&self, origin: u128) -> Option<u32> {
        qrm_protocol::ports::live_publisher_pid(origin)
    }
    fn publisher_connected(&self, origin: u128) -> bool {
        self.command_publisher_connected(origin)
    }
    fn publisher_relayed(&self, origin: u128) -> bool {
        PlantPorts::publisher_relayed(self, origin)
    }
    fn relays_only(&self, source: crate::words::SourceKind) -> bool {
        PlantPorts::relays_only(self, source == crate::words::SourceKind::Road)
    }
    #[inline]
    fn param_request_waiting(&self) -> bool {
        PlantPorts::param_request_waiting(self)
    }
    fn serve_param_request(&self, answer: &mut dyn FnMut(&ParamRequest) -> ParamResponse) -> bool {
        match self.params.receive() {
            Ok(Some(request)) => {
                let response = answer(request.payload());
                // A client gone meanwhile takes no answer: nothing to do.
                let _ = request.send_copy(response);
                true
            }
            _ => false,
        }
    }
}

/// No IPC at all: the offline run (`qrm simulate`, `qrm replay`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Offline;

impl Transport for Offline {
    fn publish_sample(&self, _: &SensorSample) -> bool {
        true
    }
    fn take_road(&self) -> Option<(RoadCommand, u128)> {
        None
    }
    fn take_damper(&self) -> Option<(DamperCommand, u128)> {
        None
    }
    fn publish_stats(&self, _: &LatencySnapshot) {}
    fn road_publishers(&self) -> usize {
        0
    }
    fn damper_publishers(&self) -> usize {
        0
    }
    fn publisher_pid(&self, _: u128) -> Option<u32> {
        None
    }
}
