//! What each record stream has stored without a gap: the seq an agent may be acknowledged up to, kept in memory so a batch that continues its stream needs no count of the table.

use std::collections::HashMap;

use convoy_proto::wire::{SeqRecord, StreamKind};

/// One stream of one robot in one run.
pub(super) type StreamKey = (String, String, StreamKind);

/// One stream's highest seq stored without a gap, and highest stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Watermark {
    upto: Option<u64>,
    max: Option<u64>,
}

/// The watermarks of the streams written since the store opened.
#[derive(Debug, Default)]
pub(super) struct Watermarks(HashMap<StreamKey, Watermark>);

impl Watermarks {
    /// The stream's highest seq without a gap once `records` (just stored) are added, if it
    /// follows from what is known: Some(upto), or None when the table must be counted.
    /// Records arrive in seq order: a batch that starts at or before the next seq, has no
    /// hole and reaches the highest seq stored extends the mark; anything else (a hole being
    /// filled below records stored past it, a stream not seen yet that does not start at 0)
    /// does not. A stream not seen yet whose batch runs from 0 without a hole is stored up to
    /// the batch's last seq at least (more may be stored: acknowledging less is safe, the rest
    /// comes again and is ignored).
    pub(super) fn extended(&self, key: &StreamKey, records: &[SeqRecord]) -> Option<Option<u64>> {
        let (first, last) = (records.first()?.seq, records.last()?.seq);
        let contiguous = records.windows(2).all(|w| w[1].seq == w[0].seq + 1);
        let Some(mark) = self.0.get(key) else {
            return (contiguous && first == 0).then_some(Some(last));
        };
        (contiguous
            && first <= mark.upto.map_or(0, |m| m + 1)
            && mark.max.is_none_or(|m| last >= m))
        .then(|| Some(mark.upto.map_or(last, |m| m.max(last))))
    }

    /// Notes the stream's mark after `records` were stored.
    pub(super) fn note(&mut self, key: StreamKey, upto: Option<u64>, records: &[SeqRecord]) {
        let last = records.last().map(|r| r.seq);
        let max = self.0.get(&key).and_then(|k| k.max).max(last).max(upto);
        self.0.insert(key, Watermark { upto, max });
    }

    /// After a failed commit what is known may be wrong: worked out from the table again.
    pub(super) fn clear(&mut self) {
        self.0.clear();
    }
}

/// The highest seq reached from 0 without a gap, given a stream's seqs in ascending order.
pub(super) fn upto_of(seqs: impl IntoIterator<Item = u64>) -> Option<u64> {
    let mut upto: Option<u64> = None;
    for seq in seqs {
        if seq != upto.map_or(0, |u| u + 1) {
            break;
        }
        upto = Some(seq);
    }
    upto
}

#[cfg(test)]
mod tests {
    use super::*;
    use convoy_proto::wire::RecordBody;

    fn recs(seqs: &[u64]) -> Vec<SeqRecord> {
        seqs.iter()
            .map(|&seq| SeqRecord {
                seq,
                param_version: 1,
                body: RecordBody::Event {
                    event: convoy_proto::wire::EventRecord {
                        time_s: 0.0,
                        kind: convoy_proto::wire::EventKind::Estop,
                        detail: String::new(),
                    },
                },
            })
            .collect()
    }

    #[test]
    fn a_continuing_batch_extends_and_a_hole_asks_for_the_table() {
        let key: StreamKey = ("r".into(), "smr8".into(), StreamKind::Event);
        let mut w = Watermarks::default();
        assert_eq!(
            w.extended(&key, &recs(&[1, 2])),
            None,
            "a stream not seen yet"
        );
        assert_eq!(w.extended(&key, &recs(&[0, 2])), None, "a hole");
        assert_eq!(
            w.extended(&key, &recs(&[0, 1])),
            Some(Some(1)),
            "a stream from 0"
        );
        w.note(key.clone(), Some(1), &recs(&[0, 1]));
        assert_eq!(w.extended(&key, &recs(&[2, 3])), Some(Some(3)));
        assert_eq!(
            w.extended(&key, &recs(&[1, 2])),
            Some(Some(2)),
            "an overlap"
        );
        assert_eq!(w.extended(&key, &recs(&[5])), None, "past a hole");
        w.note(key.clone(), Some(1), &recs(&[5]));
        assert_eq!(
            w.extended(&key, &recs(&[2, 3])),
            None,
            "filling a hole below 5"
        );
        w.clear();
        assert_eq!(w.extended(&key, &recs(&[2])), None, "forgotten");
    }

    #[test]
    fn upto_stops_at_the_first_gap() {
        assert_eq!(upto_of([]), None);
        assert_eq!(upto_of([1, 2]), None);
        assert_eq!(upto_of([0, 1, 2]), Some(2));
        assert_eq!(upto_of([0, 1, 3, 4]), Some(1));
    }
}
