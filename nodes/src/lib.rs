//! # t4d-nodes
//!
//! Every step of the Transfer4D pipeline (Maheshwari & Narain) as a node: each module holds one algorithm as
//! plain functions plus a thin [`Node`](t4d_runtime::Node) adapter. [`registry`] returns all of them.

pub mod geom;
pub mod types;

pub mod basic;

// Sources and sinks.
pub mod back_project;
pub mod capture_folder;
pub mod depth_loader;
pub mod export;
pub mod load_animated_mesh;
pub mod load_mesh;
pub mod render_depth;

// Non-rigid registration.
pub mod deform_graph;
pub mod nicp;

// Skeletonization and baselines.
pub mod curve_skeleton;
pub mod le;
pub mod skeleton;
pub mod split_bones;
pub mod ssdr;
pub mod zhang;

// Embedding, retargeting, evaluation.
pub mod bone_heat;
pub mod distortion;
pub mod embed;
pub mod evaluate;
pub mod retarget;
pub mod tracking_error;

/// Test data locations: the bundled `data/` and the shared (not shipped) `../shared/data`.
#[cfg(test)]
pub(crate) mod test_data {
    use std::path::PathBuf;

    /// A file of the shared data set (`T4D_SHARED_DATA` overrides its root), or `None` with a note when absent,
    /// so tests skip cleanly where `../shared` is not beside the checkout.
    pub fn shared(rel: &str) -> Option<PathBuf> {
        let root = std::env::var_os("T4D_SHARED_DATA")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"))
            });
        let p = root.join(rel);
        if p.exists() {
            Some(p)
        } else {
            eprintln!("skipping: {} is absent", p.display());
            None
        }
    }
}

/// A registry with every node type and value type of t4d.
pub fn registry() -> t4d_runtime::Registry {
    let mut r = t4d_runtime::Registry::new();
    types::register(&mut r);
    basic::register(&mut r);
    depth_loader::register(&mut r);
    load_animated_mesh::register(&mut r);
    load_mesh::register(&mut r);
    render_depth::register(&mut r);
    back_project::register(&mut r);
    export::register(&mut r);
    deform_graph::register(&mut r);
    nicp::register(&mut r);
    curve_skeleton::register(&mut r);
    split_bones::register(&mut r);
    ssdr::register(&mut r);
    zhang::register(&mut r);
    le::register(&mut r);
    embed::register(&mut r);
    bone_heat::register(&mut r);
    retarget::register(&mut r);
    evaluate::register(&mut r);
    distortion::register(&mut r);
    tracking_error::register(&mut r);
    // Every node's code in its cache key (issue 13): no stale entry after a code change, no VERSION to forget.
    // (A test asserts that every node has one.)
    r.set_code_fingerprints(code_fingerprint);
    r
}

mod fingerprints {
    include!(concat!(env!("OUT_DIR"), "/code_fingerprints.rs"));
}

/// The build-time fingerprint of the module that defines a node (`t4d_nodes::nicp::Nicp` → module `nicp`): a
/// hash of its normalised source and of every crate module it uses, transitively (see `build.rs`).
pub fn code_fingerprint(rust_type_path: &str) -> Option<t4d_runtime::Digest> {
    let mut parts = rust_type_path.split("::");
    if parts.next() != Some(module_path!()) {
        return None;
    }
    let module = parts.next()?;
    fingerprints::CODE_FINGERPRINTS
        .iter()
        .find(|(m, _)| *m == module)
        .map(|(_, d)| t4d_runtime::Digest(*d))
}

#[cfg(test)]
mod fingerprint_tests {
    /// Every registered node has a code fingerprint, and nodes of different modules have different ones.
    #[test]
    fn every_node_has_a_code_fingerprint() {
        let r = super::registry();
        for name in r.type_names() {
            assert!(
                r.code_fingerprint(name).is_some(),
                "{name} ({:?}) has no code fingerprint",
                r.rust_type(name)
            );
        }
        let nicp = r.code_fingerprint("NICP");
        let evaluate = r.code_fingerprint("Evaluate");
        assert_ne!(nicp, evaluate);
    }
}
