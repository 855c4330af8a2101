//! The plant's `tick` as a wake of the link: the tunnel wakes on Zenoh
//! arrivals only, and a sample published here would otherwise wait for the
//! next of them. A thread listens on `tick` (an ipc event) and rings the
//! link's own wake event (a thread-safe local one, which the tunnel names
//! after the link's node) for every tick but the link's own (event id
//! [`LINK_TICK_EVENT`], rung on a client's host after each sample brought
//! in). The name, `link/wake/<node id>`, is the tunnel's own (iceoryx2-link
//! 0.10.0, pinned): a later version that renames it leaves the tick relay
//! saying so, and samples cross on the next Zenoh arrival instead.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::service::local_threadsafe;
use qrm_bridge::note;
use qrm_protocol::ports::{self, LINK_NODE_PREFIX, LINK_TICK_EVENT};

/// Relays the ticks of `tick` not rung by a link to the wake event
/// `wake_service`, until `stop`.
pub(crate) fn relay(instance: &str, tick: &str, wake_service: &str, stop: &AtomicBool) {
    if let Err(e) = run(instance, tick, wake_service, stop) {
        note!(
            "qrm link: the tick relay stopped ({e}); samples then cross on the next Zenoh \
             arrival or within {:?}",
            crate::pace::SETTLING_INTERVAL
        );
    }
}

/// The relay; its error is said, as text, by [`relay`].
fn run(instance: &str, tick: &str, wake_service: &str, stop: &AtomicBool) -> Result<(), String> {
    let wake_node = NodeBuilder::new()
        .config(ports::iox_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<local_threadsafe::Service>()
        .map_err(|e| format!("{e:?}"))?;
    let wake = wake_node
        .service_builder(&ServiceName::new(wake_service).map_err(|e| format!("{e:?}"))?)
        .event()
        .open()
        .map_err(|e| format!("open {wake_service}: {e:?}"))?
        .notifier_builder()
        .create()
        .map_err(|e| format!("{e:?}"))?;
    let node =
        ports::node(&format!("{LINK_NODE_PREFIX}tick-{instance}")).map_err(|e| e.to_string())?;
    let tick_name = ServiceName::new(tick).map_err(|e| format!("{e:?}"))?;
    let idle = Duration::from_millis(20);
    while !stop.load(Ordering::Relaxed) {
        let Ok(svc) = node.service_builder(&tick_name).event().open() else {
            std::thread::sleep(idle);
            continue;
        };
        // Only a plant on this host rings `tick` for the link to hear; on a
        // host without one the link's own notifier is the only one, and its
        // ticks (one per sample brought in) would wake this thread for nothing,
        // on a core the clients need.
        let plant_here = || svc.dynamic_config().number_of_notifiers() > 1;
        if !plant_here() {
            std::thread::sleep(idle);
            continue;
        }
        let listener = svc
            .listener_builder()
            .create()
            .map_err(|e| format!("tick listener: {e:?}"))?;
        while !stop.load(Ordering::Relaxed) && plant_here() {
            let mut plant_ticked = false;
            let woke = listener.timed_wait(
                |a| plant_ticked |= a.id.as_value() != LINK_TICK_EVENT,
                Duration::from_millis(100),
            );
            match woke {
                Ok(_) if plant_ticked => {
                    let _ = wake.notify();
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    Ok(())
}
