//! The SQLite store: one file (WAL, synchronous FULL) with a thread of its own for writes and one for reads ([`Handle`] is the async handle to them), so no async task ever waits on SQLite. Writes are committed in groups: the thread takes every call queued, runs each in a savepoint of one transaction (record writes as they queue, every 100 ms, without one) and answers them all after its commit (one disk sync for the group), so a call answered Ok is on disk, and the sync cost is shared by as many calls as wait for it; reads, on their own connection, see what is committed and never end a group early.

mod db;
mod history;
mod records;
mod routes;
mod rows;
mod writer;

pub(super) use writer::Handle;
