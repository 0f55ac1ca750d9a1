//! The self-guided swarm controller (SPEC sections 2-4).
