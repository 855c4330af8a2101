//! What a link says about itself: which services are bridged, which Zenoh
//! peers it reaches, its failures (each kind said once, or once a second),
//! its loop counters.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::service::messaging_pattern::MessagingPattern;
use iceoryx2_link::Link;
use qrm_bridge::note;

use crate::pace::SETTLING_INTERVAL;

/// What the loop did.
#[derive(Default, Debug, Clone, Copy)]
pub(crate) struct LoopCounts {
    /// Wake-ups (a Zenoh arrival or a `tick`).
    pub(crate) wakes: u64,
    /// Awaited answers (or local publications) that came and went out at once.
    pub(crate) came: u64,
    /// Waits that ran out (`--answer-window-us`).
    pub(crate) expired: u64,
}

/// What the link says about itself.
#[derive(Default)]
pub(crate) struct Status {
    pub(crate) counts: LoopCounts,
    last_counts: Option<(Instant, LoopCounts)>,
    shown: Option<Vec<bool>>,
    pub(crate) discovery_failures: u64,
    pub(crate) propagation_failures: u64,
    last_propagation_note: Option<Instant>,
    peers: Peers,
}

/// After this long without a Zenoh peer the link says so, once.
const NO_PEER_NOTE_AFTER: Duration = Duration::from_secs(3);

/// The Zenoh peers the link reaches, as last said.
#[derive(Default)]
struct Peers {
    known: Vec<String>,
    /// When the link last had none (or started).
    alone_since: Option<Instant>,
    said_alone: bool,
}

impl Status {
    pub(crate) fn discovery_failed(&mut self, e: iceoryx2_link::DiscoveryError) {
        self.discovery_failures += 1;
        if self.discovery_failures == 1 {
            note!("qrm link: a discovery cycle failed ({e}); it is tried again within {SETTLING_INTERVAL:?}");
        }
    }

    pub(crate) fn propagation_failed(&mut self, e: iceoryx2_link::PropagateError) {
        self.propagation_failures += 1;
        if self
            .last_propagation_note
            .is_none_or(|t| t.elapsed() > Duration::from_secs(1))
        {
            self.last_propagation_note = Some(Instant::now());
            note!(
                "qrm link: relaying failed ({e}; {} failures so far); the link goes on",
                self.propagation_failures
            );
        }
    }

    /// Says when a Zenoh peer comes or goes, and once when none came for
    /// [`NO_PEER_NOTE_AFTER`]: the other host's link is what every sample
    /// and command here crosses through.
    pub(crate) fn show_peers(&mut self, now_peers: Vec<String>, endpoints: &str) {
        let p = &mut self.peers;
        let now = Instant::now();
        for zid in now_peers.iter().filter(|z| !p.known.contains(z)) {
            note!("qrm link: Zenoh peer {zid} connected");
        }
        for zid in p.known.iter().filter(|z| !now_peers.contains(z)) {
            note!("qrm link: Zenoh peer {zid} gone; nothing crosses until a peer is back");
        }
        if now_peers.is_empty() {
            let since = *p.alone_since.get_or_insert(now);
            if !p.said_alone && now - since >= NO_PEER_NOTE_AFTER {
                p.said_alone = true;
                note!(
                    "qrm link: no Zenoh peer after {NO_PEER_NOTE_AFTER:?} ({endpoints}); is the other \
                     host's `qrm link` running, and reachable from here?"
                );
            }
        } else {
            p.alone_since = None;
            p.said_alone = false;
        }
        p.known = now_peers;
    }

    pub(crate) fn every_second(&mut self) {
        let now = Instant::now();
        match self.last_counts {
            Some((t, _)) if now - t < Duration::from_secs(1) => {}
            _ => {
                self.last_counts = Some((now, self.counts));
                note!("qrm link: {:?}", self.counts);
            }
        }
    }

    /// Prints which of the instance's services are bridged, when it changes.
    /// Returns whether all of them are.
    pub(crate) fn show<B: iceoryx2_link_backend::Backend<ipc::Service>>(
        &mut self,
        link: &Link<ipc::Service, B>,
        names: &[ServiceName],
        iox: &iceoryx2::config::Config,
        verbose: bool,
    ) -> bool {
        let patterns = [
            MessagingPattern::PublishSubscribe,
            MessagingPattern::PublishSubscribe,
            MessagingPattern::PublishSubscribe,
            MessagingPattern::PublishSubscribe,
            MessagingPattern::Event,
        ];
        let now: Vec<bool> = names
            .iter()
            .zip(patterns)
            .map(|(n, p)| {
                matches!(
                    ipc::Service::details(n, iox, p),
                    Ok(Some(d)) if link.bridges().contains(d.static_details.service_hash())
                )
            })
            .collect();
        let all = now.iter().all(|&b| b);
        if self.shown.as_ref() != Some(&now) {
            let list: Vec<&str> = names
                .iter()
                .zip(&now)
                .filter(|(_, b)| **b)
                .map(|(n, _)| n.as_str())
                .collect();
            if verbose || self.shown.is_some() || !list.is_empty() {
                note!(
                    "qrm link: bridged: {}",
                    if list.is_empty() {
                        if self.shown.is_some() {
                            "nothing now"
                        } else {
                            "nothing yet"
                        }
                        .to_string()
                    } else {
                        list.join(", ")
                    }
                );
            }
            self.shown = Some(now);
        }
        all
    }
}
