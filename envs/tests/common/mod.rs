#![allow(unsafe_code)] // the counting global allocator
//! Helpers shared by the env integration tests.

pub mod counting;
