//! TODO: headless
