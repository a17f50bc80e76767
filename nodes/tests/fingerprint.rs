//! The code fingerprints of `build.rs` (issue 13): what changes a node's cache key and what does not.

#[allow(dead_code)]
#[path = "../build.rs"]
mod build_script;

use build_script::{crate_uses, declares_test_module, normalise};

const CODE: &str = r#"
//! Module doc.
use crate::geom::kabsch;
use crate::{types::Mesh, ssdr};

/// Doc comment.
pub fn f(x: f64) -> f64 {
    let s = "a // not a comment";  // a comment
    /* block */ x * 2.0 + s.len() as f64
}

#[cfg(test)]
mod tests {
    #[test]
    fn t() { assert_eq!(super::f(1.0), 2.0); }
}
"#;

#[test]
fn comments_whitespace_and_unit_tests_do_not_change_the_fingerprint() {
    let edited = CODE
        .replace(
            "/// Doc comment.",
            "/// Another doc comment,\n/// on two lines.",
        )
        .replace("// a comment", "// edited")
        .replace("x * 2.0 +", "x   *   2.0\n        +")
        .replace("assert_eq!(super::f(1.0), 2.0);", "assert!(true);");
    assert_eq!(normalise(CODE), normalise(&edited));
}

#[test]
fn code_and_string_literals_change_the_fingerprint() {
    assert_ne!(
        normalise(CODE),
        normalise(&CODE.replace("x * 2.0", "x * 3.0"))
    );
    assert_ne!(
        normalise(CODE),
        normalise(&CODE.replace("a // not a comment", "a // not a commen"))
    );
}

#[test]
fn crate_uses_follow_plain_and_grouped_paths() {
    let u: Vec<String> = crate_uses(&normalise(CODE)).into_iter().collect();
    assert_eq!(u, ["geom", "ssdr", "types"]);
}

#[test]
fn an_out_of_line_test_module_is_recognised() {
    assert!(declares_test_module(
        "pub fn f() {}\n#[cfg(test)]\nmod tests;\n"
    ));
    assert!(declares_test_module(
        "#[cfg(test)] // the unit tests\nmod   tests;"
    ));
    assert!(!declares_test_module("pub mod tests;"));
    assert!(!declares_test_module("#[cfg(test)]\nmod tests {\n}"));
}
