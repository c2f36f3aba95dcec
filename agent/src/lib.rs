//! The `agent` binary's library half: what its sub-commands share with the cross-process
//! tests (`agent bench`'s timed runs in process and over gRPC).

pub mod bench;
