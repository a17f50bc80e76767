// #[cfg(test)]: this whole file is test code (declared `#[cfg(test)] mod tests;` in its parent).
use super::errors::locate;
use super::*;

#[test]
fn locate_and_suggest() {
    let t = "(\n  nodes: {\n    \"a\": (type: \"X\"),\n  },\n)";
    assert_eq!(locate(t, &["nodes", "\"a\"", "\"X\""]), (3, 17));
    assert_eq!(
        suggest("sigmaa", ["sigma", "iterations"].into_iter()),
        ", did you mean `sigma`?"
    );
    assert_eq!(suggest("zzzzzz", ["sigma"].into_iter()), "");
}
