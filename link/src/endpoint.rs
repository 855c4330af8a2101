//! The endpoints of `qrm link --connect/--listen`, checked before Zenoh
//! sees them (Zenoh takes `tcp/127.0.0.1:99999` for a peer and retries it
//! forever), and what a link reaches: where it listens and scouts.

/// Checks `tcp/HOST:PORT` (HOST a name, an IPv4 address or a bracketed
/// IPv6 one; PORT 1-65535, or 0 to listen on a port the system picks).
/// Zenoh's `?metadata` and `#config` suffixes are allowed.
pub fn check(endpoint: &str, listen: bool) -> Result<(), String> {
    let form = "the form is tcp/HOST:PORT, e.g. tcp/192.168.1.10:7447 or tcp/[::1]:7447";
    let bare = endpoint.split(['?', '#']).next().unwrap_or(endpoint);
    let Some((proto, addr)) = bare.split_once('/') else {
        return Err(format!("no protocol: {form}"));
    };
    if proto != "tcp" {
        return Err(format!(
            "protocol `{proto}`: this qrm links over tcp only ({form})"
        ));
    }
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(format!("no port: {form}"));
    };
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port `{port}` is not in [0, 65535] ({form})"))?;
    if port == 0 && !listen {
        return Err("port 0: a peer is reached on a port of its own, in [1, 65535]".into());
    }
    let host_ok = if let Some(inner) = host.strip_prefix('[') {
        inner
            .strip_suffix(']')
            .is_some_and(|ip| ip.parse::<std::net::Ipv6Addr>().is_ok())
    } else if host.chars().all(|c| c.is_ascii_digit() || c == '.') {
        host.parse::<std::net::Ipv4Addr>().is_ok()
    } else {
        !host.is_empty()
            && host.len() <= 253
            && host
                .split('.')
                .all(|l| !l.is_empty() && l.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'))
    };
    if !host_ok {
        return Err(format!(
            "host `{host}` is not a name, an IPv4 address or a bracketed IPv6 address ({form})"
        ));
    }
    Ok(())
}

/// Where a link with `config` listens, connects and scouts, said at start:
/// with no flags Zenoh listens on every interface and scouts by multicast.
pub fn reach(config: &zenoh::Config) -> String {
    let get = |key: &str| config.get_json(key).unwrap_or_else(|_| "?".into());
    let scouting = match get("scouting/multicast/enabled").as_str() {
        "false" => "multicast scouting off".to_string(),
        _ => format!(
            "multicast scouting on {} (interface {})",
            get("scouting/multicast/address").trim_matches('"'),
            get("scouting/multicast/interface").trim_matches('"')
        ),
    };
    format!(
        "Zenoh listens on {}, connects to {}, {scouting}",
        get("listen/endpoints"),
        get("connect/endpoints")
    )
}

#[cfg(test)]
mod tests {
    use super::check;

    #[test]
    fn endpoints_are_checked_as_zenoh_would_use_them() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/plant-host.lab:7447",
            "tcp/10.0.0.2:7447#iface=eth0",
        ] {
            assert_eq!(check(ok, false), Ok(()), "{ok}");
        }
        assert_eq!(check("tcp/0.0.0.0:0", true), Ok(()));
        for (bad, says) in [
            ("tcp/127.0.0.1:99999", "port `99999` is not in [0, 65535]"),
            ("tcp/127.0.0.1:-1", "port `-1`"),
            ("tcp/[::1:7447", "host `[::1`"),
            ("tcp/127.0.0.1", "no port"),
            ("127.0.0.1:7447", "no protocol"),
            ("udp/127.0.0.1:7447", "protocol `udp`"),
            ("tcp/300.1.1.1:7447", "host `300.1.1.1`"),
            ("tcp/127.0.0.1:0", "port 0"),
            ("tcp/:7447", "host ``"),
        ] {
            let err = check(bad, false).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }
}
