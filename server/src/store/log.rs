//! The store's calls on parameter versions, events, its own notes and every log record, each
//! on either backend.

use convoy_proto::FollowerParams;
use convoy_proto::wire::{SeqRecord, StreamEnd, StreamKind};

use super::types::{EventRow, Page, ParamVersion, RecordsPage, StoreError, StreamTally};
use super::{Backend, Store, note_write, unwritable};

impl Store {
    /// Adds the next parameter version of a run; returns its number.
    pub async fn add_params(
        &self,
        run: String,
        robot: Option<String>,
        params: FollowerParams,
        now: f64,
    ) -> Result<u32, StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.add_params(&run, robot.as_deref(), &params, now))
                    .await
            }
            Backend::Postgres(pg) => pg.add_params(&run, robot.as_deref(), &params, now).await,
        };
        self.note_write(&r);
        r
    }

    pub async fn params_history(&self, run: String) -> Result<Vec<ParamVersion>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.params_history(&run)).await,
            Backend::Postgres(pg) => pg.params_history(&run).await,
        }
    }

    pub async fn ack_params(
        &self,
        run: String,
        version: u32,
        robot: String,
        now: f64,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.ack_params(&run, version, &robot, now))
                    .await
            }
            Backend::Postgres(pg) => pg.ack_params(&run, version, &robot, now).await,
        };
        self.note_write(&r);
        r
    }

    /// (version, robot) pairs acknowledged in a run.
    pub async fn param_acks(&self, run: String) -> Result<Vec<(u32, String)>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.param_acks(&run)).await,
            Backend::Postgres(pg) => pg.param_acks(&run).await,
        }
    }

    /// Adds an event. PostgreSQL away (unreachable, restarting, full): the event is held by
    /// the writer and stored, with its time, after its first commit of records once the
    /// database is back (or within a second when none come), and this answers Ok; the store
    /// still counts as away.
    pub async fn add_event(&self, event: EventRow) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.add_event(&event)).await,
            Backend::Postgres(pg) => {
                let r = pg.add_event(&event).await;
                self.note_write(&r);
                return match r {
                    Err(e) if unwritable(&e).is_some() && pg.hold_event(event) => Ok(()),
                    other => other,
                };
            }
        };
        self.note_write(&r);
        r
    }

    /// A run's events in order; with None, every event of the hall and of every run.
    pub async fn events(&self, run: Option<String>) -> Result<Vec<EventRow>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.events(run.as_deref())).await,
            Backend::Postgres(pg) => pg.events(run.as_deref()).await,
        }
    }

    /// A value kept under `key` (JSON), e.g. the e-stop latch.
    pub async fn meta(&self, key: &'static str) -> Result<Option<String>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.meta(key)).await,
            Backend::Postgres(pg) => pg.meta(key).await,
        }
    }

    /// Sets (or with None, removes) the value under `key`.
    pub async fn set_meta(
        &self,
        key: &'static str,
        value: Option<String>,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => h.write(move |db| db.set_meta(key, value.as_deref())).await,
            Backend::Postgres(pg) => pg.set_meta(key, value.as_deref()).await,
        };
        self.note_write(&r);
        r
    }

    /// Queues a batch of records (waiting only for room in the queue, the backpressure) and
    /// gives what resolves, once they are durable, to the highest seq of the stream stored
    /// without a gap (duplicates ignored): a caller can queue the next batch before this one
    /// is committed.
    pub async fn queue_records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) -> Result<
        impl Future<Output = Result<Option<u64>, StoreError>> + Send + Sync + 'static,
        StoreError,
    > {
        let answer = match &self.backend {
            Backend::Sqlite(h) => h.queue_records(run, robot, stream, records).await?,
            Backend::Postgres(pg) => pg.queue_records(run, robot, stream, records).await?,
        };
        let health = self.health.clone();
        Ok(async move {
            let result = answer.await.map_err(|_| StoreError::Closed)?;
            note_write(&health, &result);
            result
        })
    }

    /// Notes the last seq a robot's agent gave out in each stream of a run (a lower one than
    /// already noted changes nothing).
    pub async fn put_record_ends(
        &self,
        run: String,
        robot: String,
        ends: Vec<StreamEnd>,
    ) -> Result<(), StoreError> {
        let r = match &self.backend {
            Backend::Sqlite(h) => {
                h.write(move |db| db.put_record_ends(&run, &robot, &ends))
                    .await
            }
            Backend::Postgres(pg) => pg.put_record_ends(&run, &robot, &ends).await,
        };
        self.note_write(&r);
        r
    }

    /// Per robot and stream of a run: the last seq its agent reported (if it has) and the
    /// records stored.
    pub async fn record_tally(&self, run: String) -> Result<Vec<StreamTally>, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => h.read(move |db| db.record_tally(&run)).await,
            Backend::Postgres(pg) => pg.record_tally(&run).await,
        }
    }

    /// One page of a robot's stream, in seq order: at most `page.limit` records from seq
    /// `page.from_seq` on.
    pub async fn records_page(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        match &self.backend {
            Backend::Sqlite(h) => {
                h.read(move |db| db.records_page(&run, &robot, stream, page))
                    .await
            }
            Backend::Postgres(pg) => pg.records_page(&run, &robot, stream, page).await,
        }
    }

    /// Every stored record of one robot's stream, in seq order (read page by page, so a long
    /// stream does not hold the store's thread from the writers).
    pub async fn records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
    ) -> Result<Vec<SeqRecord>, StoreError> {
        let mut out: Vec<SeqRecord> = Vec::new();
        let mut page = Some(Page::first());
        while let Some(p) = page {
            let got = self
                .records_page(run.clone(), robot.clone(), stream, p)
                .await?;
            out.extend(got.records);
            page = got.next;
        }
        Ok(out)
    }
}
