//! # coordinator
//!
//! The farm's server side, as a library: the campaign folder and its lock
//! ([`folder`]), making and extending a campaign ([`campaign`]), the SQLite queue
//! where all SQL lives ([`queue`]), the pure lease core ([`lease_core`]), the single
//! writer that decides requests against the core and persists them through a
//! [`writer::Store`], SQLite when serving and an in-memory fake in tests
//! ([`writer`]), the HTTP API ([`server`], with its fast report reader
//! [`report_body`]), the merge of task snapshots into documents ([`merge`]), and
//! how a command reaches a campaign, through its coordinator or its database
//! ([`access`], [`client`]).
//!
//! It may not parse command lines or print for users: the `meander` binary (the
//! `cli` folder) does that over this library. The lease core and the merge do no
//! I/O at all.

pub mod access;
pub mod campaign;
pub mod client;
pub mod folder;
pub mod lease_core;
pub mod merge;
pub mod queue;
pub mod report_body;
pub mod server;
pub mod writer;
