//! What can go wrong when embedding a skeleton into a target ([`super::embed`]) or computing bone heat
//! ([`crate::bone_heat`]): typed, with the messages a user sees.

use super::AXES;

/// Why a mesh cannot be used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum MeshProblem {
    #[error("mesh is empty")]
    Empty,
    #[error("mesh has non-finite vertex positions")]
    NonFinite,
    #[error("a triangle refers to a missing vertex")]
    MissingVertex,
    #[error("mesh has no finite vertices")]
    NoFiniteVertices,
    #[error("mesh has no triangles")]
    NoTriangles,
    #[error("mesh has zero extent")]
    ZeroExtent,
}

/// Why a skeleton cannot be embedded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SkeletonProblem {
    #[error("skeleton has no joints")]
    NoJoints,
    #[error("skeleton has {joints} joints but {parents} parents")]
    ParentCount { joints: usize, parents: usize },
    #[error("skeleton has non-finite joint positions")]
    NonFinite,
    #[error("skeleton parents do not form a single rooted tree")]
    NotATree,
    #[error("skeleton has no root")]
    NoRoot,
    #[error("joint {0} is active but its parent is not")]
    OrphanJoint(usize),
}

/// An error of [`super::embed`] or [`crate::bone_heat`].
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EmbedError {
    #[error("axis {0:?} is not one of {AXES:?}")]
    Axis(String),
    /// `what` names the mesh (`target`, `bone heat`).
    #[error("{what}: {problem}")]
    Mesh {
        what: &'static str,
        problem: MeshProblem,
    },
    #[error("{0}")]
    Skeleton(#[from] SkeletonProblem),
    #[error("target has no finite vertices")]
    NoFiniteVertices,
    #[error("target is degenerate (no extent or no triangles)")]
    Degenerate,
    #[error("no medial samples: the target is not closed or too thin for grid_res")]
    NoMedialSamples,
    #[error("no medial spheres")]
    NoMedialSpheres,
    #[error("no sphere centres")]
    NoSphereCentres,
    #[error("kd-tree: {0}")]
    KdTree(String),
    #[error("the root joint could not be placed")]
    RootNotPlaced,
    /// No orientation embedded a joint; the last orientation's error, if any.
    #[error("no joint could be embedded{}", .0.as_ref().map_or(String::new(), |e| format!(": {e}")))]
    NothingEmbedded(Option<Box<EmbedError>>),
    /// A mesh problem found while building a distance field (no mesh name: the message is the problem's).
    #[error("{0}")]
    Field(MeshProblem),
    #[error("bone heat: {joints} joints with {parents} parents")]
    HeatJoints { joints: usize, parents: usize },
    #[error("bone heat: non-finite joint positions")]
    HeatNonFinite,
    #[error("bone heat: a parent index is out of range")]
    HeatParentOutOfRange,
    #[error("bone heat: no finite vertices")]
    HeatNoFiniteVertices,
    #[error("bone heat: degenerate target")]
    HeatDegenerate,
    #[error("bone heat: {0}")]
    HeatSolve(String),
}

impl EmbedError {
    pub(super) fn mesh(what: &'static str, problem: MeshProblem) -> Self {
        EmbedError::Mesh { what, problem }
    }
}
