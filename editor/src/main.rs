//! t4d-editor: the visual graph editor (issue 7, not started yet).
fn main() {
    eprintln!("t4d-editor is not implemented yet; use `t4d-graph eval GRAPH`.");
    std::process::exit(2);
}
