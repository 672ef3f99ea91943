//! Layers, the coupled-GAN model and their building blocks: parameters,
//! optimizers, initialisation, checkpoints.

pub mod checkpoint;
pub mod init;
pub mod layers;
pub mod model;
pub mod optim;
pub mod store;
