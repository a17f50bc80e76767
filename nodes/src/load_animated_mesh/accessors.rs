//! glTF accessor checks before any read (issue 13, found by `tests/tests/fuzz.rs`).
//!
//! The `gltf` crate's readers assert that an accessor's element size matches the Rust type they read into, and
//! compute `(count - 1) * stride` unchecked: a POSITION accessor of type SCALAR, or one with `count: 0`, panics
//! inside the crate. Every accessor the loaders read is checked here first against the glTF 2.0 spec
//! (§3.6.2.2 and the attribute tables of §3.7.2.1, §3.8, §3.11): its type and component type for its use, a
//! count of at least 1, a stride no smaller than an element, and every byte inside its buffer view and buffer.

use gltf::accessor::{DataType, Dimensions};
use gltf::animation::Property;
use gltf::mesh::Semantic;

use super::gltf_scene::GltfAsset;

/// An accessor that may not be read: which one (`what`, its index) and why.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{what} (accessor {index}): {problem}")]
pub struct AccessorError {
    /// Its use (`mesh 0 primitive 0 Positions`).
    pub what: String,
    pub index: usize,
    pub problem: AccessorProblem,
}

/// What is wrong with an accessor ([`AccessorError`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AccessorProblem {
    #[error("type {dimensions:?} of {data_type:?} is not allowed here (glTF 2.0 allows {allowed_dimensions:?} of {allowed_types:?})")]
    Type {
        dimensions: Dimensions,
        data_type: DataType,
        allowed_dimensions: &'static [Dimensions],
        allowed_types: &'static [DataType],
    },
    #[error("count is 0 (glTF requires at least 1)")]
    Empty,
    #[error("byteStride {stride} is below the element size {elem}")]
    Stride { stride: usize, elem: usize },
    #[error("{0}")]
    Data(ViewError),
    #[error("sparse indices: {0}")]
    SparseIndices(ViewError),
    #[error("sparse values: {0}")]
    SparseValues(ViewError),
}

/// Elements that do not lie inside their buffer view and its buffer.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ViewError {
    #[error("its extent overflows")]
    ExtentOverflows,
    #[error("needs {need} bytes of buffer view {view}, which has {len}")]
    BeyondView {
        need: usize,
        view: usize,
        len: usize,
    },
    #[error("the buffer view's extent overflows")]
    ViewOverflows,
    #[error("buffer view {view} ends at byte {end} of buffer {buffer}, which holds {len}")]
    BeyondBuffer {
        view: usize,
        end: usize,
        buffer: usize,
        len: usize,
    },
}

/// The (dimensions, component types) an accessor may have for one use.
struct Allowed(&'static [Dimensions], &'static [DataType]);

const FLOAT_VEC3: Allowed = Allowed(&[Dimensions::Vec3], &[DataType::F32]);
const INDICES: Allowed = Allowed(
    &[Dimensions::Scalar],
    &[DataType::U8, DataType::U16, DataType::U32],
);
const JOINTS: Allowed = Allowed(&[Dimensions::Vec4], &[DataType::U8, DataType::U16]);
const WEIGHTS: Allowed = Allowed(
    &[Dimensions::Vec4],
    &[DataType::F32, DataType::U8, DataType::U16],
);
const MAT4: Allowed = Allowed(&[Dimensions::Mat4], &[DataType::F32]);
const TIMES: Allowed = Allowed(&[Dimensions::Scalar], &[DataType::F32]);
const ROTATIONS: Allowed = Allowed(
    &[Dimensions::Vec4],
    &[
        DataType::F32,
        DataType::I8,
        DataType::U8,
        DataType::I16,
        DataType::U16,
    ],
);
const MORPH_WEIGHTS: Allowed = Allowed(
    &[Dimensions::Scalar],
    &[
        DataType::F32,
        DataType::I8,
        DataType::U8,
        DataType::I16,
        DataType::U16,
    ],
);

fn check(
    asset: &GltfAsset,
    a: &gltf::Accessor<'_>,
    allowed: &Allowed,
    what: &str,
) -> Result<(), AccessorError> {
    let at = |problem: AccessorProblem| AccessorError {
        what: what.to_string(),
        index: a.index(),
        problem,
    };
    if !allowed.0.contains(&a.dimensions()) || !allowed.1.contains(&a.data_type()) {
        return Err(at(AccessorProblem::Type {
            dimensions: a.dimensions(),
            data_type: a.data_type(),
            allowed_dimensions: allowed.0,
            allowed_types: allowed.1,
        }));
    }
    if a.count() == 0 {
        return Err(at(AccessorProblem::Empty));
    }
    let elem = a.size();
    if let Some(view) = a.view() {
        let stride = view.stride().unwrap_or(elem);
        if stride < elem {
            return Err(at(AccessorProblem::Stride { stride, elem }));
        }
        in_view(asset, &view, a.offset(), a.count(), stride, elem)
            .map_err(|e| at(AccessorProblem::Data(e)))?;
    }
    if let Some(sparse) = a.sparse() {
        let n = sparse.count();
        let idx = sparse.indices();
        let idx_size = match idx.index_type() {
            gltf::accessor::sparse::IndexType::U8 => 1,
            gltf::accessor::sparse::IndexType::U16 => 2,
            gltf::accessor::sparse::IndexType::U32 => 4,
        };
        in_view(asset, &idx.view(), idx.offset(), n, idx_size, idx_size)
            .map_err(|e| at(AccessorProblem::SparseIndices(e)))?;
        let vals = sparse.values();
        in_view(asset, &vals.view(), vals.offset(), n, elem, elem)
            .map_err(|e| at(AccessorProblem::SparseValues(e)))?;
    }
    Ok(())
}

/// Whether `count` elements of `elem` bytes, `stride` apart from `offset`, lie inside the view and its buffer.
fn in_view(
    asset: &GltfAsset,
    view: &gltf::buffer::View<'_>,
    offset: usize,
    count: usize,
    stride: usize,
    elem: usize,
) -> Result<(), ViewError> {
    if count == 0 {
        return Ok(());
    }
    let need = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(offset))
        .and_then(|x| x.checked_add(elem))
        .ok_or(ViewError::ExtentOverflows)?;
    if need > view.length() {
        return Err(ViewError::BeyondView {
            need,
            view: view.index(),
            len: view.length(),
        });
    }
    let data_len = asset.buffer_data()(view.buffer()).map_or(0, <[u8]>::len);
    let end = view
        .offset()
        .checked_add(view.length())
        .ok_or(ViewError::ViewOverflows)?;
    if end > data_len {
        return Err(ViewError::BeyondBuffer {
            view: view.index(),
            end,
            buffer: view.buffer().index(),
            len: data_len,
        });
    }
    Ok(())
}

/// Checks every accessor that [`super::gltf_scene::read_scene`] reads: positions, indices, joints and weights,
/// morph targets and inverse bind matrices.
pub fn check_scene_accessors(asset: &GltfAsset) -> Result<(), AccessorError> {
    for mesh in asset.doc.meshes() {
        for prim in mesh.primitives() {
            let name = format!("mesh {} primitive {}", mesh.index(), prim.index());
            for (sem, a) in prim.attributes() {
                let allowed = match sem {
                    Semantic::Positions => FLOAT_VEC3,
                    Semantic::Joints(_) => JOINTS,
                    Semantic::Weights(_) => WEIGHTS,
                    _ => continue,
                };
                check(asset, &a, &allowed, &format!("{name} {sem:?}"))?;
            }
            if let Some(a) = prim.indices() {
                check(asset, &a, &INDICES, &format!("{name} indices"))?;
            }
            for (t, target) in prim.morph_targets().enumerate() {
                for (a, kind) in [
                    (target.positions(), "positions"),
                    (target.normals(), "normals"),
                    (target.tangents(), "tangents"),
                ] {
                    if let Some(a) = a {
                        check(
                            asset,
                            &a,
                            &FLOAT_VEC3,
                            &format!("{name} morph target {t} {kind}"),
                        )?;
                    }
                }
            }
        }
    }
    for skin in asset.doc.skins() {
        if let Some(a) = skin.inverse_bind_matrices() {
            check(
                asset,
                &a,
                &MAT4,
                &format!("skin {} inverse bind matrices", skin.index()),
            )?;
        }
    }
    Ok(())
}

/// Checks every accessor that [`super::gltf_scene::clips`] reads: sampler times and outputs per property.
pub fn check_animation_accessors(asset: &GltfAsset) -> Result<(), AccessorError> {
    for anim in asset.doc.animations() {
        for ch in anim.channels() {
            let s = ch.sampler();
            let name = format!("animation {} channel {}", anim.index(), ch.index());
            check(asset, &s.input(), &TIMES, &format!("{name} times"))?;
            let allowed = match ch.target().property() {
                Property::Translation | Property::Scale => FLOAT_VEC3,
                Property::Rotation => ROTATIONS,
                Property::MorphTargetWeights => MORPH_WEIGHTS,
            };
            check(asset, &s.output(), &allowed, &format!("{name} values"))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    /// A one-triangle .gltf with its buffer in `a.bin`; `position` is the POSITION accessor's JSON.
    fn load(position: &str, bin_len: usize) -> Result<crate::types::Mesh, String> {
        let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
        // A unit right triangle, then zeros.
        let mut bin: Vec<u8> = [0f32, 0., 0., 1., 0., 0., 0., 1., 0.]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        bin.resize(bin_len, 0);
        std::fs::write(dir.path().join("a.bin"), bin).map_err(|e| e.to_string())?;
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
"buffers":[{{"uri":"a.bin","byteLength":{bin_len}}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":{bin_len}}}],
"accessors":[{position}]}}"#
        );
        let p = dir.path().join("m.gltf");
        std::fs::write(&p, json).map_err(|e| e.to_string())?;
        crate::load_mesh::read_mesh_file(&p).map_err(|e| e.to_string())
    }

    #[test]
    fn a_valid_triangle_loads() {
        let m = load(
            r#"{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}"#,
            36,
        );
        assert_eq!(m.map(|m| m.positions.len()), Ok(3));
    }

    /// Found by the fuzzer: the gltf crate asserted on a POSITION accessor of the wrong type.
    #[test]
    fn a_position_accessor_of_the_wrong_type_is_an_error() {
        let e = load(
            r#"{"bufferView":0,"componentType":5121,"count":3,"type":"SCALAR","min":[0,0,0],"max":[1,1,1]}"#,
            36,
        )
        .err()
        .unwrap_or_default();
        assert!(
            e.contains("Positions (accessor 0)") && e.contains("not allowed"),
            "{e}"
        );
    }

    /// Found by the fuzzer: `count: 0` overflowed `(count - 1) * stride` inside the gltf crate.
    #[test]
    fn an_empty_accessor_is_an_error() {
        let e = load(
            r#"{"bufferView":0,"componentType":5126,"count":0,"type":"VEC3","min":[0,0,0],"max":[0,0,0]}"#,
            36,
        )
        .err()
        .unwrap_or_default();
        assert!(e.contains("count is 0"), "{e}");
    }

    /// Found by the fuzzer: gltf-json's validator panicked on a POSITION naming a missing accessor.
    #[test]
    fn a_position_naming_a_missing_accessor_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.gltf");
        std::fs::write(
            &p,
            r#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}]}"#,
        )
        .unwrap();
        let e = crate::load_mesh::read_mesh_file(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("names an accessor that does not exist"), "{e}");
    }

    #[test]
    fn an_accessor_beyond_its_view_is_an_error() {
        let e = load(
            r#"{"bufferView":0,"byteOffset":24,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[0,0,0]}"#,
            36,
        )
        .err()
        .unwrap_or_default();
        assert!(
            e.contains("needs 60 bytes of buffer view 0, which has 36"),
            "{e}"
        );
    }
}
