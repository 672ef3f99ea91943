//! Data: folders of frames (DESIGN.md §7), the synthetic route, PNG output.

pub mod domain;
pub mod folder;
pub mod image_io;
pub mod synth;

pub use domain::Domain;
pub use folder::{common_positions, list_images, load_folder, probe, Channels, FrameRange, ImageSet, LoadOptions};
