//! # t4d-editor
//!
//! The visual graph editor of t4d: open and save RON graphs, a node palette from the runtime's registry,
//! typed and coloured pins (a wire between mismatched types is refused), param widgets generated from the
//! param metadata, evaluation on a worker thread with per-node badges (cached / cooking with progress / error
//! / blocked), and a 3D viewport for the selected node's output with a timeline.
//!
//! The logic lives in [`model::EditorModel`] (plain Rust, no egui) and [`worker::Worker`]; [`canvas`],
//! [`inspector`] and [`viewport`] are thin egui views over them, and [`app::EditorApp`] puts them together
//! (it runs in eframe and in egui_kittest alike).

pub mod app;
pub mod canvas;
pub mod grouping;
pub mod history;
pub mod inspector;
pub mod model;
pub mod profiler;
pub mod recent;
pub mod viewport;
pub mod watch;
pub mod worker;

pub use app::{AppOptions, EditorApp};
pub use model::EditorModel;
