//! (not yet implemented)

/// Register this module's node types.
pub fn register(_r: &mut t4d_runtime::Registry) {}
