//! When the link looks for services appearing or going (`Link::discover`).
//!
//! A discovery lists every service of the domain, reading each one's files
//! and mapping its shared memory, and nothing crosses the link meanwhile:
//! milliseconds, and far longer now and then (an unmap waits for the other
//! CPU, which a virtual machine's host may hold). Every 50 ms,
//! as the first version did, that blinded the link a tenth of the time: at
//! 1 kHz samples crossed in bunches (a client answers the newest only) and
//! some lockstep answers waited for the plant's repeat. So the link looks
//! every 50 ms only while the instance's services settle, and every second
//! once all of them are bridged and no port on them has come or gone for
//! 2 s; a port that comes or goes here (the plant or a client starting or
//! ending, read off the services' own counters) has it look at once.

use std::time::{Duration, Instant};

use iceoryx2::service::port_factory::PortFactory as _;
use qrm_protocol::ports::InstanceServices;

/// While the services settle.
pub(crate) const SETTLING_INTERVAL: Duration = Duration::from_millis(50);
/// Once they have settled.
pub(crate) const SETTLED_INTERVAL: Duration = Duration::from_secs(1);
/// How long everything must stay bridged, with the same ports, to have settled.
const SETTLE_TIME: Duration = Duration::from_secs(2);

/// The ports on the instance's services: publishers and subscribers of
/// `sensors`, `cmd/road`, `cmd/damper` and `stats`, listeners and notifiers
/// of `tick`.
type Census = [usize; 10];

fn census(s: &InstanceServices) -> Census {
    let (sensors, road, damper, stats, tick) = (
        s.sensors.dynamic_config(),
        s.road.dynamic_config(),
        s.damper.dynamic_config(),
        s.stats.dynamic_config(),
        s.tick.dynamic_config(),
    );
    [
        sensors.number_of_publishers(),
        sensors.number_of_subscribers(),
        road.number_of_publishers(),
        road.number_of_subscribers(),
        damper.number_of_publishers(),
        damper.number_of_subscribers(),
        stats.number_of_publishers(),
        stats.number_of_subscribers(),
        tick.number_of_listeners(),
        tick.number_of_notifiers(),
    ]
}

/// The discovery's pace.
pub(crate) struct DiscoveryPace {
    census: Option<Census>,
    settled_since: Option<Instant>,
    next: Instant,
}

impl DiscoveryPace {
    /// A discovery due at once.
    pub(crate) fn new(now: Instant) -> Self {
        DiscoveryPace {
            census: None,
            settled_since: None,
            next: now,
        }
    }

    /// A discovery is due: its time came, or a port came or went.
    pub(crate) fn due(&mut self, now: Instant, services: &InstanceServices) -> bool {
        let census = Some(census(services));
        if census != self.census {
            self.census = census;
            self.settled_since = None;
            return true;
        }
        now >= self.next
    }

    /// A discovery ran at `now`, after which `all_bridged` said whether every
    /// service of the instance is bridged.
    pub(crate) fn discovered(&mut self, now: Instant, all_bridged: bool) {
        self.next = now + self.interval(now, all_bridged);
    }

    /// How long until the next discovery is due by the clock.
    pub(crate) fn until_next(&self, now: Instant) -> Duration {
        self.next.saturating_duration_since(now)
    }

    fn interval(&mut self, now: Instant, all_bridged: bool) -> Duration {
        if !all_bridged {
            self.settled_since = None;
            return SETTLING_INTERVAL;
        }
        let since = *self.settled_since.get_or_insert(now);
        if now - since >= SETTLE_TIME {
            SETTLED_INTERVAL
        } else {
            SETTLING_INTERVAL
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pace() -> (DiscoveryPace, Instant) {
        let t0 = Instant::now();
        (DiscoveryPace::new(t0), t0)
    }

    #[test]
    fn it_looks_every_50_ms_until_everything_is_bridged() {
        let (mut p, t0) = pace();
        for i in 0..100 {
            let now = t0 + i * SETTLING_INTERVAL;
            p.discovered(now, false);
            assert_eq!(p.until_next(now), SETTLING_INTERVAL);
        }
    }

    #[test]
    fn it_looks_every_second_once_bridged_for_2_s() {
        let (mut p, t0) = pace();
        let mut now = t0;
        let mut intervals = Vec::new();
        while now < t0 + Duration::from_secs(5) {
            p.discovered(now, true);
            intervals.push(p.until_next(now));
            now += p.until_next(now);
        }
        let settling = intervals
            .iter()
            .take_while(|&&d| d == SETTLING_INTERVAL)
            .count();
        assert_eq!(settling as u32, SETTLE_TIME.as_millis() as u32 / 50);
        assert!(intervals[settling..].iter().all(|&d| d == SETTLED_INTERVAL));
        // A service no longer bridged: back to 50 ms, and 2 s to settle again.
        p.discovered(now, false);
        assert_eq!(p.until_next(now), SETTLING_INTERVAL);
        let later = now + SETTLING_INTERVAL;
        p.discovered(later, true);
        assert_eq!(p.until_next(later), SETTLING_INTERVAL);
    }
}
