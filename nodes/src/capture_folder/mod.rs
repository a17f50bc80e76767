//! Capture folders: the on-disk layouts of a depth video, described once for the reader
//! ([`DepthLoader`](crate::depth_loader::DepthLoader)) and the writer
//! ([`RenderDepth`](crate::render_depth::RenderDepthNode)'s `out_dir`).
//!
//! Layouts found automatically (pattern "auto" in [`find_depth_files`], [`find_mask_files`]; camera files by
//! [`find_camera_file`]), all frames sorted by the *number* in their names (the last run of
//! digits, so `2.png` comes before `10.png`):
//! - Transfer4D / DeepDeform / DeformingThings4D: `depth/*.png` (16-bit), `intrinsics.txt` or `cam_intr.txt`
//!   (3×3 K or a 4×4 matrix whose upper-left 3×3 is K), optional `mask/` with the same numbers
//!   (`000000.png` or `000000_shirt.png`), optional `cam_to_world.txt` / `extrinsics.txt` / `cam_extr.txt` (4×4
//!   camera-to-world). [`write_transfer4d_folder`] writes this layout: `depth/000000.png`… (16-bit millimetres),
//!   `mask/000000.png`… (8-bit 0/255), `intrinsics.txt` (3×3 K) and `cam_to_world.txt` (4×4);
//! - KillingFusion / TUM style: `depth_%06d.png`, `omask_%06d.png`, `intrinsics_kinect1.txt` in one folder;
//! - OpenEXR float depth in metres (`*.exr`; channel Z, depth, Y or R, else the first). NaN/inf = invalid.
//!
//! Explicit patterns are relative to the folder, with `*`/`?` wildcards and printf-style `%06d` standing for the
//! frame number ([`list_pattern`]).
//!
//! By concern:
//! - `layout.rs`: the names and patterns of each layout, frame numbers, finding a folder's files;
//! - `camera.rs`: the intrinsics and extrinsics text formats, read and written, and the camera checks;
//! - `read.rs`: decoding depth (16-bit PNG, OpenEXR) and mask PNGs into a frame in metres;
//! - `write.rs`: writing a depth video in the Transfer4D layout.

mod camera;
mod layout;
mod read;
mod write;

pub use camera::{
    cam_to_world_text, check_camera, check_intrinsics, intrinsics_text, parse_extrinsics,
    parse_intrinsics, read_numbers, IntrinsicsError, FOCAL_RANGE, MAX_PRINCIPAL_POINT,
};
pub use layout::{
    find_camera_file, find_depth_files, find_mask_files, frame_file_name, frame_number, glob_match,
    list_pattern, written_frame, CameraFileNames, CAM_TO_WORLD_FILE, DEPTH_DIR, EXTRINSICS_NAMES,
    FLAT_DEPTH_PATTERNS, FLAT_MASK_PATTERNS, FRAME_DIGITS, INTRINSICS_FILE, INTRINSICS_NAMES,
    MASK_DIR, MASK_DIRS, NOT_DEPTH_PREFIXES,
};
pub(crate) use layout::{mask_key, masks_for, same_key};
pub(crate) use read::load_frame;
pub use read::{read_depth_exr, read_depth_png, read_mask_png, MAX_FRAME_PIXELS};
pub use write::{quantize_mm, write_transfer4d_folder};

#[cfg(test)]
pub(crate) mod tests;
