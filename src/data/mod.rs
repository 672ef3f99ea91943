//! Data: folders of frames (DESIGN.md §7), the synthetic route, PNG output.

pub mod image_io;
pub mod synth;
