//! Shared helpers for the workspace-level behaviour tests.
