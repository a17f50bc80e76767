//! Test node types and helpers shared by the scenario tests (`scenarios.rs`, `groups.rs`).
// Tests may panic on failure: unwrap/expect in the helpers outside #[test] too.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![allow(dead_code)]

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use t4d_runtime::prelude::*;
use t4d_runtime::{params, Cache, Evaluator, EventLog, Graph};

params! {
    struct ConstP { value: f64 = 0.0, "value", range(-1e9, 1e9); }
}
pub struct Const;
impl Node for Const {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Const", 1, "Test", "a number")
            .output("out", PortType::Scalar, "")
            .params::<ConstP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        Outputs::new().with("out", Scalar(ctx.params::<ConstP>()?.value))
    }
}

params! {
    struct AddP { offset: f64 = 0.0, "offset"; }
}
pub struct Add;
impl Node for Add {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Add", 1, "Test", "a + b + offset")
            .input("a", PortType::Scalar, "")
            .optional_input("b", PortType::Scalar, "")
            .output("out", PortType::Scalar, "")
            .params::<AddP>()
    }
    fn cook(&self, ctx: &CookCtx, i: &Inputs) -> Result<Outputs, NodeError> {
        let b = i.get_opt::<Scalar>("b")?.map_or(0.0, |s| s.0);
        Outputs::new().with(
            "out",
            Scalar(i.get::<Scalar>("a")?.0 + b + ctx.params::<AddP>()?.offset),
        )
    }
}

params! {
    struct ClampP { max: f64 = 1.0, "upper bound"; }
}
/// min(a, max): changing `max` above the input leaves the output unchanged (early cutoff).
pub struct Clamp;
impl Node for Clamp {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Clamp", 1, "Test", "min(a, max)")
            .input("a", PortType::Scalar, "")
            .output("out", PortType::Scalar, "")
            .params::<ClampP>()
    }
    fn cook(&self, ctx: &CookCtx, i: &Inputs) -> Result<Outputs, NodeError> {
        Outputs::new().with(
            "out",
            Scalar(i.get::<Scalar>("a")?.0.min(ctx.params::<ClampP>()?.max)),
        )
    }
}

params! {
    struct FailP { panic: bool = false, "panic instead of returning an error"; }
}
pub struct Fail;
impl Node for Fail {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Fail", 1, "Test", "always fails")
            .input("a", PortType::Scalar, "")
            .output("out", PortType::Scalar, "")
            .params::<FailP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        if ctx.params::<FailP>()?.panic {
            panic!("boom");
        }
        Err(NodeError::invalid("bad input on purpose"))
    }
}

pub static READS: AtomicUsize = AtomicUsize::new(0);
params! {
    struct ReadP { path: std::path::PathBuf = "in.txt".into(), "file to read", input_file(); }
}
/// Reads a number from a text file.
pub struct ReadNum;
impl Node for ReadNum {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("ReadNum", 1, "Test", "number from a file")
            .output("out", PortType::Scalar, "")
            .params::<ReadP>()
    }
    fn cook(&self, ctx: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        READS.fetch_add(1, Ordering::SeqCst);
        let p = ctx.params::<ReadP>()?.path;
        let t = std::fs::read_to_string(&p).map_err(|e| NodeError::io(&p, e))?;
        let v: f64 = t
            .trim()
            .parse()
            .map_err(|_| NodeError::io(&p, "not a number"))?;
        Outputs::new().with("out", Scalar(v))
    }
}

params! {
    struct WriteP { path: std::path::PathBuf = "out.txt".into(), "file to write", output_file(); }
}
/// Writes its input to a file.
pub struct WriteNum;
impl Node for WriteNum {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("WriteNum", 1, "Test", "writes a number")
            .input("a", PortType::Scalar, "")
            .output("files", PortType::Files, "")
            .params::<WriteP>()
    }
    fn cook(&self, ctx: &CookCtx, i: &Inputs) -> Result<Outputs, NodeError> {
        let p = ctx.params::<WriteP>()?.path;
        write_atomic(&p, format!("{}", i.get::<Scalar>("a")?.0).as_bytes())
            .map_err(|e| NodeError::io(&p, e))?;
        ctx.wrote(&p);
        Outputs::new().with(
            "files",
            Files {
                files: vec![(p.display().to_string(), String::new())],
            },
        )
    }
}

/// Takes a Files input (for wire type-mismatch tests).
pub struct TakeFiles;
impl Node for TakeFiles {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("TakeFiles", 1, "Test", "")
            .input("files", PortType::Files, "")
            .output("out", PortType::Scalar, "")
    }
    fn cook(&self, _: &CookCtx, _: &Inputs) -> Result<Outputs, NodeError> {
        Outputs::new().with("out", Scalar(0.0))
    }
}

pub fn registry() -> Arc<Registry> {
    let mut r = Registry::new();
    r.register(Const);
    r.register(Add);
    r.register(Clamp);
    r.register(Fail);
    r.register(ReadNum);
    r.register(WriteNum);
    r.register(TakeFiles);
    Arc::new(r)
}

pub fn parse(text: &str, dir: &Path) -> Graph {
    Graph::parse(text, Some(&dir.join("g.ron")), dir.to_path_buf()).expect("graph parses")
}

pub fn ev(reg: &Arc<Registry>, cache: Arc<Cache>, log: &EventLog) -> Evaluator {
    Evaluator::new(reg.clone(), cache).with_events(log.sink())
}

pub fn v(res: &t4d_runtime::EvalResult, node: &str) -> f64 {
    res.output(node, "out")
        .and_then(|v| v.get::<Scalar>())
        .map(|s| s.0)
        .unwrap_or(f64::NAN)
}
