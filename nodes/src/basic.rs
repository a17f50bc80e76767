//! Small utility nodes on scalars: used by runtime tests and the overhead benchmark, and handy for
//! parameter sweeps.

use t4d_runtime::prelude::*;

t4d_runtime::params! {
    /// Parameters of [`Constant`].
    pub struct ConstantParams {
        value: f64 = 0.0, "the number to output";
    }
}

/// Outputs a number.
pub struct Constant;

impl Node for Constant {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Constant", 1, "Utility", "Outputs a number.")
            .output("out", PortType::Scalar, "the number")
            .params::<ConstantParams>()
    }
    fn cook(&self, ctx: &CookCtx, _inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: ConstantParams = ctx.params()?;
        Outputs::new().with("out", Scalar(p.value))
    }
}

t4d_runtime::params! {
    /// Parameters of [`Add`].
    pub struct AddParams {
        offset: f64 = 0.0, "added to the sum";
    }
}

/// Adds two numbers and an offset (`b` optional).
pub struct Add;

impl Node for Add {
    fn info(&self) -> NodeInfo {
        NodeInfo::new("Add", 1, "Utility", "a + b + offset")
            .input("a", PortType::Scalar, "first term")
            .optional_input("b", PortType::Scalar, "second term (0 when unconnected)")
            .output("out", PortType::Scalar, "the sum")
            .params::<AddParams>()
    }
    fn cook(&self, ctx: &CookCtx, inputs: &Inputs) -> Result<Outputs, NodeError> {
        let p: AddParams = ctx.params()?;
        let a = inputs.get::<Scalar>("a")?.0;
        let b = inputs.get_opt::<Scalar>("b")?.map_or(0.0, |s| s.0);
        Outputs::new().with("out", Scalar(a + b + p.offset))
    }
}

/// Register this module's node types.
pub fn register(r: &mut Registry) {
    r.register(Constant);
    r.register(Add);
}
