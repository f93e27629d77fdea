//! The README's layout table matches the tree: every module and folder under `src/` is in it,
//! and every `src/` path it names exists.

use std::path::Path;

fn layout_table() -> String {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
        .expect("README.md");
    let start = readme.find("\n## Layout\n").expect("README has a Layout section");
    let rest = &readme[start + 1..];
    let end = rest[3..].find("\n## ").map_or(rest.len(), |i| i + 3);
    rest[..end].to_string()
}

/// The `src/...` paths in backticks in the table.
fn named_paths(table: &str) -> Vec<String> {
    table
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| s.starts_with("src/"))
        .map(str::to_string)
        .collect()
}

#[test]
fn every_src_entry_is_in_the_layout_table() {
    let table = layout_table();
    let named = named_paths(&table);
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut missing = Vec::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().into_string().unwrap();
        let (file, dir) = match name.strip_suffix(".rs") {
            Some(stem) => (format!("src/{stem}.rs"), format!("src/{stem}/")),
            None => (format!("src/{name}.rs"), format!("src/{name}/")),
        };
        if !named.iter().any(|p| *p == file || *p == dir) {
            missing.push(name);
        }
    }
    assert!(missing.is_empty(), "src entries not in the README's layout table: {missing:?}");
}

#[test]
fn every_src_path_in_the_layout_table_exists() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let stale: Vec<String> =
        named_paths(&layout_table()).into_iter().filter(|p| !root.join(p).exists()).collect();
    assert!(stale.is_empty(), "the README's layout table names paths that do not exist: {stale:?}");
}
