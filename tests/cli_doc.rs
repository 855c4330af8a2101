//! `docs/cli.md` against the binary: the `--help` of every command, found by
//! walking the command lists the help itself prints (so a new command cannot
//! be missed), must stand in the file verbatim, one section per command in
//! the order of the walk. `QRM_BLESS_CLI_DOC=1` rewrites the file from the
//! binary, keeping the text before the first section and each section's
//! prose around its help.

use std::process::Command;

const DOC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md");
const BLESS: &str = "QRM_BLESS_CLI_DOC";
/// A section starts with this and the command, in backticks, e.g. "## `qrm study latency`".
const HEADING: &str = "## `qrm";
const FENCE_OPEN: &str = "```text";
const FENCE_CLOSE: &str = "```";

/// One command: its words after `qrm`, and what `--help` prints for it.
struct Help {
    path: Vec<String>,
    text: String,
}

impl Help {
    fn title(&self) -> String {
        std::iter::once("qrm")
            .chain(self.path.iter().map(String::as_str))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

fn help_of(path: &[String]) -> String {
    // The environment of a user who set nothing: clap prints an `env`
    // argument's value in the help, and QRM_IOX_CONFIG is one.
    let out = Command::new(env!("CARGO_BIN_EXE_qrm"))
        .args(path)
        .arg("--help")
        .env_remove("QRM_IOX_CONFIG")
        .env_remove("COLUMNS")
        .output()
        .expect("qrm runs");
    assert!(
        out.status.success(),
        "qrm {} --help failed: {}",
        path.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("the help is UTF-8")
}

/// The commands a help lists under "Commands:" (an entry is indented by two
/// spaces; a wrapped description by more), without clap's own `help`.
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| *l != "Commands:")
        .skip(1)
        .take_while(|l| !l.is_empty())
        .filter_map(|l| l.strip_prefix("  "))
        .filter(|l| !l.starts_with(' '))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(String::from)
        .collect()
}

/// Every command from `qrm` down, each before its subcommands.
fn walk(path: Vec<String>, into: &mut Vec<Help>) {
    let text = help_of(&path);
    let subs = subcommands(&text);
    into.push(Help {
        path: path.clone(),
        text,
    });
    for sub in subs {
        let mut next = path.clone();
        next.push(sub);
        walk(next, into);
    }
}

/// A section of the file: its title, the prose before the help, the help
/// block's text, the prose after it.
struct Section {
    title: String,
    before: String,
    block: Option<String>,
    after: String,
}

/// The file as the text before the first section and its sections.
fn parse(doc: &str) -> (String, Vec<Section>) {
    let mut preamble = String::new();
    let mut sections: Vec<Section> = Vec::new();
    let mut in_block = false;
    for line in doc.split_inclusive('\n') {
        let bare = line.trim_end_matches('\n');
        if !in_block && bare.starts_with(HEADING) && bare.ends_with('`') {
            sections.push(Section {
                title: bare[4..bare.len() - 1].to_string(),
                before: String::new(),
                block: None,
                after: String::new(),
            });
            continue;
        }
        let Some(s) = sections.last_mut() else {
            preamble.push_str(line);
            continue;
        };
        if in_block {
            if bare == FENCE_CLOSE {
                in_block = false;
            } else {
                s.block.get_or_insert_with(String::new).push_str(line);
            }
        } else if bare == FENCE_OPEN && s.block.is_none() {
            in_block = true;
            s.block = Some(String::new());
        } else if s.block.is_none() {
            s.before.push_str(line);
        } else {
            s.after.push_str(line);
        }
    }
    (preamble, sections)
}

/// The file as it should be: the file's own prose, the binary's help, one
/// blank line between sections and one newline at the end.
fn render(preamble: &str, old: &[Section], helps: &[Help]) -> String {
    let mut doc = preamble.trim_end_matches('\n').to_string();
    for h in helps {
        if !doc.is_empty() {
            doc.push_str("\n\n");
        }
        let title = h.title();
        let prose = old.iter().find(|s| s.title == title);
        doc.push_str(&format!("## `{title}`\n"));
        doc.push_str(prose.map_or("\n", |s| s.before.as_str()));
        doc.push_str(FENCE_OPEN);
        doc.push('\n');
        doc.push_str(&h.text);
        if !h.text.ends_with('\n') {
            doc.push('\n');
        }
        doc.push_str(FENCE_CLOSE);
        doc.push('\n');
        doc.push_str(prose.map_or("", |s| s.after.as_str()));
        doc.truncate(doc.trim_end_matches('\n').len());
    }
    doc.push('\n');
    doc
}

/// A line diff of `old` against `new` (`-` only in old, `+` only in new),
/// unchanged lines shown only next to a change.
fn diff(old: &str, new: &str) -> String {
    let a: Vec<&str> = old.lines().collect();
    let b: Vec<&str> = new.lines().collect();
    // lcs[i][j]: the longest common subsequence of a[i..] and b[j..].
    let mut lcs = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for i in (0..a.len()).rev() {
        for j in (0..b.len()).rev() {
            lcs[i][j] = if a[i] == b[j] {
                lcs[i + 1][j + 1] + 1
            } else {
                lcs[i + 1][j].max(lcs[i][j + 1])
            };
        }
    }
    let mut lines: Vec<(char, &str)> = Vec::new();
    let (mut i, mut j) = (0, 0);
    while i < a.len() || j < b.len() {
        if i < a.len() && j < b.len() && a[i] == b[j] {
            lines.push((' ', a[i]));
            i += 1;
            j += 1;
        } else if i < a.len() && (j == b.len() || lcs[i + 1][j] >= lcs[i][j + 1]) {
            lines.push(('-', a[i]));
            i += 1;
        } else {
            lines.push(('+', b[j]));
            j += 1;
        }
    }
    let near_change = |k: usize| {
        let lo = k.saturating_sub(2);
        let hi = (k + 3).min(lines.len());
        lines[lo..hi].iter().any(|(c, _)| *c != ' ')
    };
    let mut out = String::new();
    let mut skipped = false;
    for (k, (c, line)) in lines.iter().enumerate() {
        if near_change(k) {
            if skipped {
                out.push_str("  ...\n");
                skipped = false;
            }
            out.push_str(&format!("{c} {line}\n"));
        } else {
            skipped = true;
        }
    }
    out
}

/// What differs, section by section: a help that changed, a command the
/// file lacks, a section of a command the binary no longer has.
fn report(old: &[Section], helps: &[Help]) -> String {
    let mut out = String::new();
    for h in helps {
        let title = h.title();
        match old.iter().find(|s| s.title == title) {
            None => out.push_str(&format!("`{title}`: no section in docs/cli.md\n")),
            Some(s) if s.block.as_deref() != Some(h.text.as_str()) => {
                out.push_str(&format!(
                    "`{title}`: docs/cli.md (-) against `{title} --help` (+):\n"
                ));
                out.push_str(&diff(s.block.as_deref().unwrap_or(""), &h.text));
            }
            Some(_) => {}
        }
    }
    for s in old {
        if !helps.iter().any(|h| h.title() == s.title) {
            out.push_str(&format!("`{}`: a section for no command\n", s.title));
        }
    }
    out
}

#[test]
fn cli_md_holds_every_commands_help() {
    let mut helps = Vec::new();
    walk(Vec::new(), &mut helps);
    // The walk found the nested commands too, not only the top level.
    for nested in ["qrm study latency", "qrm bench loop"] {
        assert!(
            helps.iter().any(|h| h.title() == nested),
            "`{nested}` not found walking the help's command lists"
        );
    }
    let doc = std::fs::read_to_string(DOC).unwrap_or_default();
    let (preamble, sections) = parse(&doc);
    let want = render(&preamble, &sections, &helps);
    if std::env::var_os(BLESS).is_some_and(|v| v == "1") {
        std::fs::write(DOC, &want).expect("docs/cli.md written");
        return;
    }
    if want != doc {
        let mut why = report(&sections, &helps);
        if why.is_empty() {
            why = diff(&doc, &want);
        }
        panic!(
            "docs/cli.md is not the binary's --help:\n{why}\nTo rewrite it from the binary \
             (the prose around each block is kept): QRM_BLESS_CLI_DOC=1 cargo test --profile \
             test-release --workspace --features qrm/zenoh --test end_to_end cli_doc::"
        );
    }
}
