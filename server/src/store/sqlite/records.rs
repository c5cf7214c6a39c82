//! Every log record in SQLite: batches stored with their stream's watermark, record ends,
//! tallies and pages in seq order.

use convoy_proto::wire::{RecordBody, SeqRecord, StreamEnd, StreamKind};
use rusqlite::params;

use super::db::{Db, contiguous_upto, named};
use crate::store::types::{Page, RecordsPage, StoreError, StreamTally};
use crate::store::watermark::StreamKey;

impl Db {
    /// Stores a batch (duplicates ignored) and returns the highest seq up to which the stream is
    /// stored without a gap, if any.
    pub(crate) fn insert_records(
        &mut self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        records: &[SeqRecord],
    ) -> Result<Option<u64>, StoreError> {
        let tx = &self.conn;
        {
            let mut st = tx.prepare_cached(
                "INSERT OR IGNORE INTO records (run_id, robot, stream, seq, param_version, body) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            )?;
            let mut ev = tx.prepare_cached(
                "INSERT INTO events (run_id, robot, t, kind, detail) VALUES (?1, ?2, ?3, ?4, ?5)",
            )?;
            for r in records {
                let body = serde_json::to_string(&r.body).unwrap_or_default();
                let inserted = st.execute(params![
                    run,
                    robot,
                    stream.as_str(),
                    r.seq as i64,
                    r.param_version,
                    body
                ])?;
                // An agent's event enters the run's events once, however often it is resent.
                if let (1, RecordBody::Event { event }) = (inserted, &r.body) {
                    ev.execute(params![
                        run,
                        robot,
                        event.time_s,
                        event.kind.as_str(),
                        event.detail
                    ])?;
                }
            }
        }
        let key: StreamKey = (run.to_string(), robot.to_string(), stream);
        let upto = match self.watermarks.extended(&key, records) {
            Some(upto) => upto,
            None => contiguous_upto(tx, run, robot, stream)?,
        };
        self.watermarks.note(key, upto, records);
        Ok(upto)
    }

    pub(crate) fn put_record_ends(
        &self,
        run: &str,
        robot: &str,
        ends: &[StreamEnd],
    ) -> Result<(), StoreError> {
        let mut st = self.conn.prepare_cached(
            "INSERT INTO record_ends (run_id, robot, stream, produced) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (run_id, robot, stream) DO UPDATE SET produced = MAX(produced, excluded.produced)",
        )?;
        for e in ends {
            st.execute(params![run, robot, e.stream.as_str(), e.produced() as i64])?;
        }
        Ok(())
    }

    pub(crate) fn record_tally(&self, run: &str) -> Result<Vec<StreamTally>, StoreError> {
        let c = &self.conn;
        let rows = |sql: &str| -> Result<Vec<(String, StreamKind, u64)>, StoreError> {
            let mut st = c.prepare(sql)?;
            let rows = st.query_map(params![run], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    named(r, 1, StreamKind::from_name)?,
                    r.get::<_, i64>(2)? as u64,
                ))
            })?;
            Ok(rows.collect::<Result<_, _>>()?)
        };
        let ends = rows("SELECT robot, stream, produced FROM record_ends WHERE run_id = ?1")?;
        let counts = rows(
            "SELECT robot, stream, COUNT(*) FROM records WHERE run_id = ?1 GROUP BY robot, stream",
        )?;
        Ok(crate::store::types::tally(ends, counts))
    }

    /// Every stored record of one robot's stream, in seq order.
    pub(crate) fn records_page(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        let c = &self.conn;
        let mut st = c.prepare_cached(
            "SELECT seq, param_version, body FROM records
             WHERE run_id = ?1 AND robot = ?2 AND stream = ?3 AND seq >= ?4 ORDER BY seq LIMIT ?5",
        )?;
        let rows = st
            .query_map(
                params![
                    run,
                    robot,
                    stream.as_str(),
                    page.first_seq_i64(),
                    page.limit
                ],
                |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, u32>(1)?,
                        r.get::<_, String>(2)?,
                    ))
                },
            )?
            .collect::<Result<Vec<_>, _>>()?;
        Ok(RecordsPage::of_rows(page, rows))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::EventKind;
    use convoy_proto::wire::EventRecord;

    #[test]
    fn a_resent_event_enters_the_runs_events_once() {
        let dir = std::env::temp_dir().join(format!("convoy-store-events-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut db = Db::open(&dir.join("convoy.sqlite")).unwrap_or_else(|e| panic!("{e}"));
        let rec = |seq| SeqRecord {
            seq,
            param_version: 1,
            body: RecordBody::Event {
                event: EventRecord {
                    time_s: 1_797_000_000.5 + seq as f64,
                    kind: EventKind::Estop,
                    detail: format!("e-stop {seq}"),
                },
            },
        };
        for batch in [vec![rec(0)], vec![rec(0), rec(1)], vec![rec(1)]] {
            db.insert_records("run-1", "smr8", StreamKind::Event, &batch)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        let events = db.events(Some("run-1")).unwrap_or_else(|e| panic!("{e}"));
        let details: Vec<&str> = events.iter().map(|e| e.detail.as_str()).collect();
        assert_eq!(details, ["e-stop 0", "e-stop 1"]);
        assert_eq!(events[0].robot.as_deref(), Some("smr8"));
        assert_eq!(events[0].kind, EventKind::Estop);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
