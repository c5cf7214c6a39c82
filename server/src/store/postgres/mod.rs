//! The PostgreSQL store: one connection for the API's reads and writes (queries pipelined), and a writer task of its own that gathers record batches and clock offsets and commits them in one transaction, many records per statement; both reconnect when the database comes back.

mod client;
mod history;
mod peers;
mod pg;
mod records;
mod routes;
mod rows;
mod writer;

pub(super) use pg::Pg;
