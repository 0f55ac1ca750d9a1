//! World models, radio, lockstep engine, metrics.
