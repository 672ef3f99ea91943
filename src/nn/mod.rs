//! Layers' building blocks: parameters, optimizers, initialisation, checkpoints.

pub mod checkpoint;
pub mod init;
pub mod optim;
pub mod param;
pub mod store;
