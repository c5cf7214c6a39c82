//! A response body written by blocking code (an MCAP or zip writer) through a bounded
//! channel: a download is sent while it is written, in memory of a few chunks however long.

use std::io::{self, Write};

use axum::body::{Body, Bytes};
use tokio::sync::mpsc;

/// Bytes gathered before they go to the client as one chunk.
const CHUNK_BYTES: usize = 64 * 1024;
/// Chunks written and not yet sent, at most: then the writer waits for the client.
const CHUNKS_IN_FLIGHT: usize = 8;

type Chunk = Result<Bytes, io::Error>;

/// The writing end of a body: what is written goes to the client in chunks of
/// [`CHUNK_BYTES`]; a write waits while [`CHUNKS_IN_FLIGHT`] chunks are on their way, and
/// fails once the client has gone.
#[derive(Debug)]
pub struct PipeWriter {
    tx: mpsc::Sender<Chunk>,
    buf: Vec<u8>,
    sent_bytes: u64,
}

impl PipeWriter {
    fn send(&mut self) -> io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let chunk = std::mem::replace(&mut self.buf, Vec::with_capacity(CHUNK_BYTES));
        self.sent_bytes += chunk.len() as u64;
        self.tx
            .blocking_send(Ok(Bytes::from(chunk)))
            .map_err(|_| io::Error::new(io::ErrorKind::BrokenPipe, "the client went away"))
    }

    /// Sends what is left: the body ends once the writer is dropped after this.
    pub fn finish(mut self) -> io::Result<u64> {
        self.send()?;
        Ok(self.sent_bytes)
    }
}

impl Write for PipeWriter {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        self.buf.extend_from_slice(data);
        if self.buf.len() >= CHUNK_BYTES {
            self.send()?;
        }
        Ok(data.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Why a piped body could not be written to its end.
pub type PipeError = Box<dyn std::error::Error + Send + Sync>;

/// A body that `write` writes on a blocking thread. If `write` fails the body ends in an
/// error (the client's download breaks off rather than looking whole), and the failure is
/// logged once, with `what` was being written.
pub fn pipe(
    what: String,
    write: impl FnOnce(PipeWriter) -> Result<u64, PipeError> + Send + 'static,
) -> Body {
    let (tx, mut rx) = mpsc::channel::<Chunk>(CHUNKS_IN_FLIGHT);
    let on_error = tx.clone();
    tokio::task::spawn_blocking(move || {
        let w = PipeWriter {
            tx,
            buf: Vec::with_capacity(CHUNK_BYTES),
            sent_bytes: 0,
        };
        match write(w) {
            Ok(bytes) => tracing::debug!(what, bytes, "download sent"),
            Err(e) => {
                tracing::warn!(what, error = %e, "a download broke off");
                let _ = on_error.blocking_send(Err(io::Error::other(e.to_string())));
            }
        }
    });
    Body::from_stream(futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_body_is_sent_whole_in_chunks_and_a_failure_breaks_it_off() {
        let whole = pipe("whole".into(), |mut w| {
            for i in 0..100_000u32 {
                w.write_all(&i.to_le_bytes())?;
            }
            Ok(w.finish()?)
        });
        let bytes = axum::body::to_bytes(whole, 1 << 22).await;
        assert_eq!(bytes.map(|b| b.len()).ok(), Some(400_000));

        let broken = pipe("broken".into(), |mut w| {
            w.write_all(&[7; 3 * CHUNK_BYTES])?;
            Err("the store went away".into())
        });
        let got = axum::body::to_bytes(broken, 1 << 22).await;
        assert!(
            got.is_err(),
            "a body whose writer failed must not end as if whole"
        );
    }
}
