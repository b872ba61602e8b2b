//! Helpers for system tests that start real arcrl processes.
