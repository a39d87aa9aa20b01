//! TODO: plant
