//! Every log record in PostgreSQL: batches queued for the writer, record ends, tallies and
//! pages in seq order.

use convoy_proto::wire::{SeqRecord, StreamEnd, StreamKind};
use tokio::sync::oneshot;

use super::pg::Pg;
use super::rows::*;
use super::writer::*;
use crate::store::types::{Page, RecordsAnswer, RecordsPage, StoreError, StreamTally};

impl Pg {
    pub(crate) async fn queue_records(
        &self,
        run: String,
        robot: String,
        stream: StreamKind,
        records: Vec<SeqRecord>,
    ) -> Result<RecordsAnswer, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.writer
            .send(Gathered::Records {
                key: (run, robot, stream),
                records,
                reply,
            })
            .await
            .map_err(|_| StoreError::Closed)?;
        Ok(answer)
    }

    pub(crate) async fn put_record_ends(
        &self,
        run: &str,
        robot: &str,
        ends: &[StreamEnd],
    ) -> Result<(), StoreError> {
        for e in ends {
            self.execute(
                "INSERT INTO record_ends (run_id, robot, stream, produced) VALUES ($1, $2, $3, $4)
                 ON CONFLICT (run_id, robot, stream)
                 DO UPDATE SET produced = GREATEST(record_ends.produced, EXCLUDED.produced)",
                &[&run, &robot, &e.stream.as_str(), &(e.produced() as i64)],
            )
            .await?;
        }
        Ok(())
    }

    pub(crate) async fn record_tally(&self, run: &str) -> Result<Vec<StreamTally>, StoreError> {
        let mut sets = Vec::new();
        for sql in [
            "SELECT robot, stream, produced FROM record_ends WHERE run_id = $1",
            "SELECT robot, stream, COUNT(*) FROM records WHERE run_id = $1 GROUP BY robot, stream",
        ] {
            let rows = self.query(sql, &[&run]).await?;
            let mut set = Vec::with_capacity(rows.len());
            for r in &rows {
                let stream: &str = r.try_get(1)?;
                if let Some(stream) = StreamKind::from_name(stream) {
                    set.push((
                        r.try_get::<_, String>(0)?,
                        stream,
                        r.try_get::<_, i64>(2)? as u64,
                    ));
                }
            }
            sets.push(set);
        }
        let counts = sets.pop().unwrap_or_default();
        let ends = sets.pop().unwrap_or_default();
        Ok(crate::store::types::tally(ends, counts))
    }

    pub(crate) async fn records_page(
        &self,
        run: &str,
        robot: &str,
        stream: StreamKind,
        page: Page,
    ) -> Result<RecordsPage, StoreError> {
        let limit = i64::from(page.limit);
        let rows = self
            .query(
                "SELECT seq, param_version, body FROM records
                 WHERE run_id = $1 AND robot = $2 AND stream = $3 AND seq >= $4
                 ORDER BY seq LIMIT $5",
                &[
                    &run,
                    &robot,
                    &stream.as_str(),
                    &page.first_seq_i64(),
                    &limit,
                ],
            )
            .await?;
        let rows = rows
            .iter()
            .map(|r| Ok((r.try_get::<_, i64>(0)?, version(r, 1)?, r.try_get(2)?)))
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(RecordsPage::of_rows(page, rows))
    }
}
