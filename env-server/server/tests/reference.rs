//! The generated reference pages: the committed ones are what `describe` writes, and what they
//! say holds in the code (every default quoted in a field's doc is the default, every range
//! shown is the one the configuration enforces, every observation element is listed).

use osteodrill_server::describe;
use osteodrill_sim::ModelConfig;

fn docs_reference() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/reference")
}

#[test]
fn the_committed_pages_are_what_describe_writes() {
    let mut stale = Vec::new();
    for (path, page) in describe::pages() {
        let committed = std::fs::read_to_string(docs_reference().join(&path)).unwrap_or_default();
        if committed != page {
            stale.push(path);
        }
    }
    assert!(
        stale.is_empty(),
        "docs/reference pages differ from the code: {stale:?}; regenerate with \
         `cargo run --release -p osteodrill-cli -- describe --write-docs docs/reference`"
    );
}

/// The numbers of a leaf: one, or an interval's two.
fn numbers(v: &toml::Value) -> Vec<f64> {
    match v {
        toml::Value::Float(x) => vec![*x],
        toml::Value::Integer(i) => vec![*i as f64],
        toml::Value::Array(items) => items.iter().flat_map(numbers).collect(),
        _ => vec![],
    }
}

/// The numbers after "Default " in a doc, if it quotes them (`Default 0.05`, `Default 1e-4`,
/// `Default [60, 85]`).
fn quoted_default(doc: &str) -> Option<Vec<f64>> {
    let after = doc.split("Default ").nth(1)?;
    let number = |s: &str| -> Option<f64> {
        let token: String = s
            .trim()
            .chars()
            .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | 'e' | '-' | '+'))
            .collect();
        token.trim_end_matches('.').parse().ok()
    };
    match after.strip_prefix('[') {
        Some(list) => {
            let (list, _) = list.split_once(']')?;
            list.split(',').map(number).collect()
        }
        None => Some(vec![number(after)?]),
    }
}

#[test]
fn every_default_a_field_doc_quotes_is_the_codes() {
    let mut wrong = Vec::new();
    for row in describe::configuration() {
        let actual = numbers(&row.default);
        let Some(quoted) = quoted_default(row.doc) else {
            continue;
        };
        // Docs round (0.118 for 0.1183…): three significant figures.
        let close = |q: f64, a: f64| (q - a).abs() <= 5e-3 * a.abs().max(1e-300);
        if quoted.len() != actual.len() || !quoted.iter().zip(&actual).all(|(q, a)| close(*q, *a)) {
            wrong.push(format!(
                "{}: doc says {quoted:?}, code {actual:?}",
                row.path
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "field docs quoting a stale default: {wrong:#?}"
    );
}

#[test]
fn every_field_is_listed_and_every_range_shown_is_enforced() {
    let rows = describe::configuration();
    let defaults: toml::Table =
        toml::from_str(&toml::to_string(&ModelConfig::default()).unwrap()).unwrap();
    fn leaves(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
        for (k, v) in t {
            match v.as_table() {
                Some(sub) => leaves(sub, &format!("{prefix}{k}."), out),
                None => out.push(format!("{prefix}{k}")),
            }
        }
    }
    let mut all = Vec::new();
    leaves(&defaults, "", &mut all);
    let mut listed: Vec<String> = rows.iter().map(|r| r.path.clone()).collect();
    all.sort();
    listed.sort();
    assert_eq!(listed, all);
    let mut checked = 0;
    for row in rows.iter().filter(|r| r.default.is_float()) {
        let Some((lo, hi)) = row.range else { continue };
        let (table, field) = row.path.rsplit_once('.').unwrap();
        let default = row.default.as_float().unwrap();
        assert!(
            (lo..=hi).contains(&default),
            "{}: default outside {lo} … {hi}",
            row.path
        );
        // Just past either end is refused, naming the field.
        for outside in [hi + hi.abs().max(1e-9), lo - lo.abs().max(1e-9)] {
            let doc = format!("[{table}]\n{field} = {outside:e}\n");
            let err = ModelConfig::from_toml(&doc).expect_err(&doc).to_string();
            assert!(err.contains(field), "{doc}: {err}");
        }
        checked += 1;
    }
    assert!(checked > 100, "only {checked} ranges checked");
    // Every choice shown for a string field is accepted, and the default is one of them.
    let mut strings = 0;
    for row in rows.iter().filter(|r| r.default.is_str()) {
        let (table, field) = row.path.rsplit_once('.').unwrap();
        assert!(row.choices.len() >= 2, "{}: {:?}", row.path, row.choices);
        assert!(row
            .choices
            .iter()
            .any(|c| c == row.default.as_str().unwrap()));
        for choice in &row.choices {
            ModelConfig::from_toml(&format!("[{table}]\n{field} = \"{choice}\"\n"))
                .unwrap_or_else(|e| panic!("{}: {choice}: {e}", row.path));
        }
        strings += 1;
    }
    assert!(strings >= 5, "only {strings} string fields");
}

#[test]
fn a_task_page_lists_every_element_of_its_spaces() {
    let page = describe::task_page("FeedControl-v3").unwrap();
    // 22 observation elements, 2 action elements, 17 info fields, each a row `| i | `name` |`.
    for name in [
        "depth_m",
        "felt_behind_16mm",
        "temperature_c",
        "feed",
        "trigger",
        "alarm_time_s",
    ] {
        assert!(page.contains(&format!("| `{name}` |")), "{name}");
    }
    assert!(page.contains("| 21 | `felt_behind_16mm` |"));
    let old = describe::task_page("osteodrill/Breakthrough-v3").unwrap();
    assert!(old.contains("An older version") && old.contains("- v4: ") && old.contains("- v5: "));
    assert!(describe::task_page("FeedControl-v1")
        .unwrap_err()
        .to_string()
        .contains("retired"));
}
