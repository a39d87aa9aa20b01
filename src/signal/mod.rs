//! TODO: signal
