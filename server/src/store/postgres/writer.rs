//! The writer task: record batches and clock offsets gathered for a window and committed in
//! one transaction, many records per statement; events the database could not take kept
//! until it can.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use convoy_proto::wire::{RecordBody, SeqRecord};
use tokio::sync::{mpsc, oneshot};
use tokio_postgres::{Client, Config};

use super::client::*;
use crate::store::types::{EventRow, StoreError, unwritable};
use crate::store::watermark::{StreamKey, Watermarks, upto_of};

/// A write for the writer task.
pub(super) enum Gathered {
    Records {
        key: StreamKey,
        records: Vec<SeqRecord>,
        reply: oneshot::Sender<Result<Option<u64>, StoreError>>,
    },
    ClockOffset {
        id: String,
        offset_s: f64,
    },
    /// An event the database could not take when it came: kept until it can.
    Held(EventRow),
}

/// How often the writer tries again to store held events while nothing else comes.
pub(super) const HELD_RETRY: Duration = Duration::from_secs(1);

/// Waits for the next group of writes: false once every handle is dropped and the queue is
/// empty. The group gathers for up to [`RECORD_WINDOW`].
pub(super) async fn gather(
    rx: &mut mpsc::Receiver<Gathered>,
    group: &mut Vec<Gathered>,
    holding: bool,
) -> bool {
    let first = if holding {
        match tokio::time::timeout(HELD_RETRY, rx.recv()).await {
            Ok(Some(job)) => Some(job),
            Ok(None) => return false,
            Err(_) => None,
        }
    } else {
        match rx.recv().await {
            Some(job) => Some(job),
            None => return false,
        }
    };
    let Some(first) = first else {
        return true;
    };
    group.push(first);
    let deadline = tokio::time::Instant::now() + RECORD_WINDOW;
    while group.len() < QUEUE {
        tokio::select! {
            job = rx.recv() => match job {
                Some(job) => group.push(job),
                None => break,
            },
            () = tokio::time::sleep_until(deadline) => break,
        }
    }
    true
}

/// The writer: each group in one transaction; on a failure every batch of the group is told
/// (the agents keep them and send them again), and the connection is made again if it closed.
pub(super) async fn write_loop(
    config: Config,
    mut client: Option<Client>,
    mut rx: mpsc::Receiver<Gathered>,
) {
    let mut marks = Watermarks::default();
    let mut group = Vec::with_capacity(QUEUE);
    let mut held: Vec<EventRow> = Vec::new();
    // The last failure logged, so one that repeats is said once.
    let mut said: Option<String> = None;
    while gather(&mut rx, &mut group, !held.is_empty()).await {
        take_held(&mut group, &mut held);
        if client.as_ref().is_none_or(Client::is_closed) {
            client = open_client(&config).await.ok();
        }
        let t0 = std::time::Instant::now();
        let result = match client.as_mut() {
            Some(c) => write_group(c, &mut marks, &group).await,
            None => Err(StoreError::PgUnavailable {
                reason: "database unreachable",
                detail: "cannot connect".into(),
            }),
        };
        let took_ms = t0.elapsed().as_secs_f64() * 1e3;
        if took_ms > 100.0 {
            tracing::info!(took_ms, batches = group.len(), "store: a slow commit");
        }
        if result.is_ok()
            && !held.is_empty()
            && let Some(c) = client.as_ref()
        {
            store_held(c, &mut held).await;
        }
        let uptos = match result {
            Ok(uptos) => {
                said = None;
                uptos.into_iter().map(Ok).collect::<Vec<_>>()
            }
            Err(e) => {
                marks.clear();
                let message = e.to_string();
                if unwritable(&e).is_none() && said.as_deref() != Some(message.as_str()) {
                    tracing::error!(error = %e, batches = group.len(),
                        "store: records not stored; their agents send them again");
                    said = Some(message);
                }
                group.iter().map(|_| Err(e.again())).collect()
            }
        };
        let mut uptos = uptos.into_iter();
        for job in group.drain(..) {
            if let Gathered::Records { reply, .. } = job {
                let _ = reply.send(uptos.next().unwrap_or(Err(StoreError::Closed)));
            }
        }
    }
}

/// Moves the group's held events to `held`, kept across failed commits (past [`QUEUE`] the
/// oldest are dropped, said in the log).
pub(super) fn take_held(group: &mut Vec<Gathered>, held: &mut Vec<EventRow>) {
    let jobs = std::mem::take(group);
    for job in jobs {
        match job {
            Gathered::Held(e) => held.push(e),
            other => group.push(other),
        }
    }
    if held.len() > QUEUE {
        let dropped = held.len() - QUEUE;
        held.drain(..dropped);
        tracing::error!(
            dropped,
            "store: away too long; the oldest held events are lost"
        );
    }
}

/// The columns of a group's records, one array per column (one statement for them all).
#[derive(Default)]
pub(super) struct Columns {
    run: Vec<String>,
    robot: Vec<String>,
    stream: Vec<&'static str>,
    seq: Vec<i64>,
    version: Vec<i64>,
    body: Vec<String>,
}

/// Writes one group; gives each batch's highest seq stored without a gap, in order.
pub(super) async fn write_group(
    client: &mut Client,
    marks: &mut Watermarks,
    group: &[Gathered],
) -> Result<Vec<Option<u64>>, StoreError> {
    let mut cols = Columns::default();
    let mut offsets: HashMap<&str, f64> = HashMap::new();
    for job in group {
        match job {
            Gathered::Records { key, records, .. } => {
                for r in records {
                    cols.run.push(key.0.clone());
                    cols.robot.push(key.1.clone());
                    cols.stream.push(key.2.as_str());
                    cols.seq.push(r.seq as i64);
                    cols.version.push(i64::from(r.param_version));
                    cols.body
                        .push(serde_json::to_string(&r.body).unwrap_or_default());
                }
            }
            Gathered::ClockOffset { id, offset_s } => {
                offsets.insert(id, *offset_s);
            }
            Gathered::Held(_) => {}
        }
    }
    let tx = client.transaction().await?;
    let inserted: HashSet<(String, String, String, i64)> = tx
        .query(
            "INSERT INTO records (run_id, robot, stream, seq, param_version, body)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::text[], $4::int8[], $5::int8[], $6::text[])
             ON CONFLICT DO NOTHING
             RETURNING run_id, robot, stream, seq",
            &[&cols.run, &cols.robot, &cols.stream, &cols.seq, &cols.version, &cols.body],
        )
        .await?
        .iter()
        .map(|r| Ok((r.try_get(0)?, r.try_get(1)?, r.try_get(2)?, r.try_get(3)?)))
        .collect::<Result<_, StoreError>>()?;
    insert_new_events(&tx, group, &inserted).await?;
    if !offsets.is_empty() {
        let (ids, values): (Vec<&str>, Vec<f64>) = offsets.into_iter().unzip();
        tx.execute(
            "UPDATE robots SET clock_offset_s = u.o
             FROM UNNEST($1::text[], $2::float8[]) AS u(id, o) WHERE robots.id = u.id",
            &[&ids, &values],
        )
        .await?;
    }
    let mut uptos = Vec::new();
    for job in group {
        let Gathered::Records { key, records, .. } = job else {
            continue;
        };
        let upto = match marks.extended(key, records) {
            Some(upto) => upto,
            None => contiguous_upto(&tx, key).await?,
        };
        marks.note(key.clone(), upto, records);
        uptos.push(upto);
    }
    tx.commit().await?;
    Ok(uptos)
}

/// Stores the events held while the database was away, with their own times, apart from
/// the records (a failure of theirs never holds records back): kept for the next try while
/// the database is away, dropped (and said) on any other failure.
pub(super) async fn store_held(client: &Client, held: &mut Vec<EventRow>) {
    let run: Vec<Option<&str>> = held.iter().map(|e| e.run.as_deref()).collect();
    let robot: Vec<Option<&str>> = held.iter().map(|e| e.robot.as_deref()).collect();
    let t: Vec<f64> = held.iter().map(|e| e.t).collect();
    let kind: Vec<&str> = held.iter().map(|e| e.kind.as_str()).collect();
    let detail: Vec<&str> = held.iter().map(|e| e.detail.as_str()).collect();
    let by: Vec<Option<&str>> = held.iter().map(|e| e.by.as_deref()).collect();
    let stored = client
        .execute(
            "INSERT INTO events (run_id, robot, t, kind, detail, by_name)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::float8[], $4::text[], $5::text[], $6::text[])",
            &[&run, &robot, &t, &kind, &detail, &by],
        )
        .await
        .map_err(StoreError::from);
    match stored {
        Ok(_) => {
            tracing::warn!(
                events = held.len(),
                "store: events held while it was away stored"
            );
            held.clear();
        }
        Err(e) if unwritable(&e).is_some() => {}
        Err(e) => {
            tracing::error!(error = %e, lost = held.len(), "store: events held while it was away cannot be stored");
            held.clear();
        }
    }
}

/// An agent's event enters the run's events once, however often it is resent: those of the
/// records just inserted.
pub(super) async fn insert_new_events(
    tx: &tokio_postgres::Transaction<'_>,
    group: &[Gathered],
    inserted: &HashSet<(String, String, String, i64)>,
) -> Result<(), StoreError> {
    let (mut run, mut robot, mut t, mut kind, mut detail) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for job in group {
        let Gathered::Records { key, records, .. } = job else {
            continue;
        };
        for r in records {
            let RecordBody::Event { event } = &r.body else {
                continue;
            };
            let id = (
                key.0.clone(),
                key.1.clone(),
                key.2.as_str().to_string(),
                r.seq as i64,
            );
            if inserted.contains(&id) {
                run.push(key.0.as_str());
                robot.push(key.1.as_str());
                t.push(event.time_s);
                kind.push(event.kind.as_str());
                detail.push(event.detail.as_str());
            }
        }
    }
    if !run.is_empty() {
        tx.execute(
            "INSERT INTO events (run_id, robot, t, kind, detail)
             SELECT * FROM UNNEST($1::text[], $2::text[], $3::float8[], $4::text[], $5::text[])",
            &[&run, &robot, &t, &kind, &detail],
        )
        .await?;
    }
    Ok(())
}

/// A stream's highest seq without a gap, counted from the table.
pub(super) async fn contiguous_upto(
    tx: &tokio_postgres::Transaction<'_>,
    key: &StreamKey,
) -> Result<Option<u64>, StoreError> {
    let (run, robot, stream) = (key.0.as_str(), key.1.as_str(), key.2.as_str());
    let row = tx
        .query_one(
            "SELECT COUNT(*), MAX(seq) FROM records WHERE run_id = $1 AND robot = $2 AND stream = $3",
            &[&run, &robot, &stream],
        )
        .await?;
    let (count, max): (i64, Option<i64>) = (row.try_get(0)?, row.try_get(1)?);
    match max {
        None => Ok(None),
        Some(m) if m + 1 == count => Ok(Some(m as u64)),
        Some(_) => {
            let rows = tx
                .query(
                    "SELECT seq FROM records WHERE run_id = $1 AND robot = $2 AND stream = $3
                     ORDER BY seq",
                    &[&run, &robot, &stream],
                )
                .await?;
            let seqs = rows
                .iter()
                .map(|r| r.try_get::<_, i64>(0).map(|s| s as u64))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(upto_of(seqs))
        }
    }
}
