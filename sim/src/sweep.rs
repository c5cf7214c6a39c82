//! Sweeps: every ordering of a convoy's robots run for several seeds across every core
//! (rayon), ranked by the worst follower's cross-track error.

use rayon::prelude::*;

use crate::lockstep::{self, SimConfig};

/// Every ordering of `ids` (the leader first), in lexicographic order of positions.
pub fn permutations(ids: &[String]) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut idx: Vec<usize> = (0..ids.len()).collect();
    loop {
        out.push(idx.iter().map(|&i| ids[i].clone()).collect());
        // The next permutation of the indices, or done.
        let Some(k) = (1..idx.len()).rev().find(|&k| idx[k - 1] < idx[k]) else {
            return out;
        };
        let pivot = k - 1;
        let Some(j) = (pivot + 1..idx.len()).rev().find(|&j| idx[j] > idx[pivot]) else {
            return out;
        };
        idx.swap(pivot, j);
        idx[k..].reverse();
    }
}

/// One ordering's result over its seeds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OrderingResult {
    pub order: Vec<String>,
    /// Per seed, the largest of the followers' cross-track means.
    pub worst_cross_track_m: Vec<f64>,
    /// Their mean over the seeds: the ranking key (lower is better).
    pub mean_worst_cross_track_m: f64,
    /// Per position (1 = first follower), the cross-track mean averaged over the seeds.
    pub cross_track_by_position_m: Vec<f64>,
    pub collisions: u32,
    pub completed: usize,
    pub seeds: usize,
}

/// Runs `base` with each ordering of its `ids` for seeds 1..=`seeds` on `threads` threads
/// (0: every core); the results ranked best first.
pub fn orderings(
    base: &SimConfig,
    seeds: u64,
    threads: usize,
) -> Result<Vec<OrderingResult>, rayon::ThreadPoolBuildError> {
    let orders = permutations(&base.ids);
    let jobs: Vec<(usize, u64)> = (0..orders.len())
        .flat_map(|o| (1..=seeds).map(move |s| (o, s)))
        .collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let runs: Vec<(usize, Option<convoy_analysis::RunReport>)> = pool.install(|| {
        jobs.par_iter()
            .map(|&(o, seed)| {
                let cfg = SimConfig {
                    ids: orders[o].clone(),
                    seed,
                    ..base.clone()
                };
                let report = lockstep::run(&cfg, |_| {})
                    .ok()
                    .map(|out| convoy_analysis::report::compute(&out.run));
                (o, report)
            })
            .collect()
    });
    let mut results: Vec<OrderingResult> = orders
        .iter()
        .enumerate()
        .map(|(o, order)| summarise(order, runs.iter().filter(|(k, _)| *k == o).map(|(_, r)| r)))
        .collect();
    results.sort_by(|a, b| {
        a.mean_worst_cross_track_m
            .total_cmp(&b.mean_worst_cross_track_m)
    });
    Ok(results)
}

/// One ordering's seeds into its result; a run that could not start counts as not completed
/// with an infinite error.
fn summarise<'a>(
    order: &[String],
    reports: impl Iterator<Item = &'a Option<convoy_analysis::RunReport>>,
) -> OrderingResult {
    let mut worst = Vec::new();
    let mut by_position: Vec<f64> = vec![0.0; order.len().saturating_sub(1)];
    let (mut collisions, mut completed, mut seeds) = (0, 0, 0);
    for r in reports {
        seeds += 1;
        let Some(r) = r else {
            worst.push(f64::INFINITY);
            continue;
        };
        collisions += r.collisions;
        completed += usize::from(r.completed);
        let means: Vec<f64> = r.followers.iter().map(|f| f.cross_track_m.mean).collect();
        worst.push(means.iter().copied().fold(0.0, f64::max));
        for (acc, m) in by_position.iter_mut().zip(&means) {
            *acc += m;
        }
    }
    let n = seeds.max(1) as f64;
    OrderingResult {
        order: order.to_vec(),
        mean_worst_cross_track_m: worst.iter().sum::<f64>() / n,
        worst_cross_track_m: worst,
        cross_track_by_position_m: by_position.iter().map(|s| s / n).collect(),
        collisions,
        completed,
        seeds,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_robots_have_24_distinct_orderings() {
        let ids: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let all = permutations(&ids);
        assert_eq!(all.len(), 24);
        let distinct: std::collections::BTreeSet<_> = all.iter().collect();
        assert_eq!(distinct.len(), 24);
        assert_eq!(all[0], ids);
        assert_eq!(permutations(&ids[..1]).len(), 1);
    }
}
