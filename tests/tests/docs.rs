//! The README stays a front page, and every document it and the others
//! link to exists.

use std::path::Path;

use oodtool_tests::workspace_root;

/// Relative link targets `[text](target)` of a Markdown text.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(end) = rest.find(')') {
            let target = &rest[..end];
            if !target.starts_with("http") && !target.starts_with('#') {
                out.push(target.split('#').next().unwrap().to_owned());
            }
        }
    }
    out
}

fn check_links(doc: &Path) {
    let text = std::fs::read_to_string(doc).unwrap();
    for target in links(&text) {
        let path = doc.parent().unwrap().join(&target);
        assert!(
            path.exists(),
            "{}: the link `{target}` leads nowhere",
            doc.display()
        );
    }
}

#[test]
fn the_readme_is_a_front_page_and_its_links_resolve() {
    let root = workspace_root();
    let readme = root.join("README.md");
    let size = std::fs::metadata(&readme).unwrap().len();
    assert!(
        size <= 12288,
        "README.md is {size} bytes; the front page holds at most 12288"
    );
    check_links(&readme);
    let text = std::fs::read_to_string(&readme).unwrap();
    let linked = links(&text);
    assert!(linked.len() >= 10, "{linked:?}");
    for doc in linked.iter().filter(|l| l.ends_with(".md")) {
        check_links(&root.join(doc));
    }
}
