//! Data: folders of frames (DESIGN.md §7). Nordland layouts and the synthetic
//! route arrive with their issues.

pub mod folder;

pub use folder::{list_images, load_folder, Channels, FrameRange, ImageSet, LoadOptions};
