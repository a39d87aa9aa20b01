//! Headless (scripted / JSON) front ends of the computing subcommands.

pub mod identify;
pub mod pretrain;
