//! `qrm set` and `qrm get`: live tuning from the command line.

use std::time::Duration;

use anyhow::{bail, Context, Result};
use qrm_clients::Tuner;
use qrm_plant::error::show_number;
use qrm_protocol::params::{param_flags, ParamRequest, ParamResponse};
use qrm_view::params::{accepted, as_json, parameter_header, parameter_row};

use super::args::{GetArgs, SetArgs};

fn timeout(s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
        bail!(
            "--timeout-s = {} is not allowed: must be in (0, 3600] s",
            show_number(s)
        );
    }
    Ok(Duration::from_secs_f64(s))
}

/// A parameter name as the plant can be asked for it: not empty, and no
/// longer than the request's field (a longer one would be cut to another).
fn check_name<'a>(text: &str, name: &'a str) -> Result<&'a str> {
    let name = name.trim();
    if name.is_empty() {
        bail!("`{text}`: no parameter name (`qrm get` lists them)");
    }
    if name.len() > qrm_protocol::params::NAME_BYTES {
        bail!(
            "`{name}` is {} bytes: a parameter name has at most {} (`qrm get` lists them)",
            name.len(),
            qrm_protocol::params::NAME_BYTES
        );
    }
    Ok(name)
}

/// `NAME=VALUE` as a name and a number; anything else is refused here,
/// before the plant is asked.
fn parse_change(text: &str) -> Result<(&str, f64)> {
    let Some((name, value)) = text.split_once('=') else {
        bail!("`{text}`: a change is NAME=VALUE, e.g. c_s_nm_rad=12000");
    };
    let name = check_name(text, name)?;
    let v: f64 = value
        .trim()
        .parse()
        .with_context(|| format!("`{text}`: the value `{value}` is not a number"))?;
    Ok((name, v))
}

/// `qrm set`: exit 0 when every change was accepted, 1 when one was refused.
pub fn set(a: &SetArgs) -> Result<i32> {
    let changes: Vec<(&str, f64)> = a
        .changes
        .iter()
        .map(|c| parse_change(c))
        .collect::<Result<_>>()?;
    let mut tuner = Tuner::connect(&a.instance, timeout(a.timeout_s)?)
        .with_context(|| format!("cannot tune instance `{}`", a.instance))?;
    let flags = if a.allow_looser {
        param_flags::ALLOW_LOOSER
    } else {
        0
    };
    let mut refused = 0;
    for (name, value) in changes {
        let r = tuner
            .request(ParamRequest::set(name, value, flags, 0))
            .with_context(|| format!("{name}={}", show_number(value)))?;
        if !r.ok() {
            refused += 1;
        }
        if a.json {
            println!("{}", as_json(&r));
        } else if r.ok() {
            println!("{}", accepted(&r));
        } else {
            eprintln!("refused: {name}={}: {}", show_number(value), r.reason());
        }
    }
    Ok(i32::from(refused > 0))
}

/// `qrm get`.
pub fn get(a: &GetArgs) -> Result<i32> {
    let mut tuner = Tuner::connect(&a.instance, timeout(a.timeout_s)?)
        .with_context(|| format!("cannot reach instance `{}`", a.instance))?;
    let answers: Vec<ParamResponse> = if a.names.is_empty() {
        let first = tuner.request(ParamRequest::list(0, 0))?;
        let mut all = vec![first];
        for i in 1..first.count {
            all.push(tuner.request(ParamRequest::list(i, 0))?);
        }
        all
    } else {
        a.names
            .iter()
            .map(|n| {
                let n = check_name(n, n)?;
                tuner.request(ParamRequest::get(n, 0)).map_err(Into::into)
            })
            .collect::<Result<_>>()?
    };
    let mut refused = 0;
    if !a.json {
        println!("{}", parameter_header());
    }
    for (i, r) in answers.iter().enumerate() {
        if a.json {
            println!("{}", as_json(r));
            continue;
        }
        let name = if r.name().is_empty() {
            a.names.get(i).map_or("?", |s| s.as_str())
        } else {
            r.name()
        };
        refused += u32::from(!r.ok());
        println!("{}", parameter_row(name, r));
    }
    Ok(i32::from(refused > 0 && !a.names.is_empty()))
}
