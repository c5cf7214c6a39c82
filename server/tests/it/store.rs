//! The store's contract, run alike on SQLite and on PostgreSQL (a throwaway cluster from scripts/dev-postgres.sh): what is written is read back, duplicates are stored once, gaps hold the acknowledgement back, and a reopened store has it all.

use crate::common;

use common::DevPostgres;
use convoy_proto::Preset;
use convoy_proto::wire::{
    EventKind, EventRecord, RecordBody, Role, SeqRecord, StreamEnd, StreamKind,
};
use convoy_server::model::{RunRow, RunState};
use convoy_server::store::{EventRow, Held, Page, RouteRow, Store, StoreUrl};

fn ok<T, E: std::fmt::Display>(r: Result<T, E>) -> T {
    r.unwrap_or_else(|e| panic!("{e}"))
}

fn event(seq: u64) -> SeqRecord {
    SeqRecord {
        seq,
        param_version: 1,
        body: RecordBody::Event {
            event: EventRecord {
                time_s: 1_797_000_000.0 + seq as f64,
                kind: EventKind::Estop,
                detail: format!("stop {seq}"),
            },
        },
    }
}

/// Queues a batch and waits until it is durable: the highest seq without a gap.
async fn store_batch(store: &Store, seqs: &[u64]) -> Option<u64> {
    let batch = seqs.iter().map(|&s| event(s)).collect();
    let answer = ok(store
        .queue_records("run-a".into(), "smr8".into(), StreamKind::Event, batch)
        .await);
    ok(answer.await)
}

fn run_row() -> RunRow {
    RunRow {
        id: "run-a".into(),
        state: RunState::Created,
        order: vec!["smr8".into(), "smr15".into()],
        route: "drive @v0.2 :($drivendist > 1)".into(),
        preset: Preset::V2,
        created_at: 1_797_000_000.0,
        started_at: None,
        finished_at: None,
    }
}

/// The seqs stored of smr8's event stream in run-a.
async fn stored_seqs(store: &Store) -> Vec<u64> {
    let records = ok(store
        .records("run-a".into(), "smr8".into(), StreamKind::Event)
        .await);
    records.iter().map(|r| r.seq).collect()
}

/// Writes one of everything and reads it back.
async fn writes_and_reads(store: &Store) {
    ok(store
        .upsert_robot(
            "smr8".into(),
            Role::Leader,
            "0.1".into(),
            "URG-04LX".into(),
            1.0,
        )
        .await);
    ok(store.insert_run(run_row()).await);
    ok(store
        .set_run_state("run-a".into(), RunState::Running, 2.0)
        .await);
    let run = ok(store.run("run-a".into()).await).unwrap_or_else(|| panic!("run-a not stored"));
    assert_eq!((run.state, run.started_at), (RunState::Running, Some(2.0)));
    assert_eq!(run.order, ["smr8", "smr15"]);
    assert_eq!(ok(store.runs().await).len(), 1);
    assert!(ok(store.run("run-none".into()).await).is_none());

    let p = Preset::V2.params();
    assert_eq!(
        ok(store.add_params("run-a".into(), None, p.clone(), 3.0).await),
        1
    );
    let to = Some("smr15".to_string());
    assert_eq!(ok(store.add_params("run-a".into(), to, p, 4.0).await), 2);
    let history = ok(store.params_history("run-a".into()).await);
    assert_eq!(
        history.iter().map(|v| v.version).collect::<Vec<_>>(),
        [1, 2]
    );
    assert_eq!(history[1].robot.as_deref(), Some("smr15"));
    for _ in 0..2 {
        ok(store
            .ack_params("run-a".into(), 2, "smr15".into(), 5.0)
            .await);
    }
    assert_eq!(
        ok(store.param_acks("run-a".into()).await),
        [(2, "smr15".to_string())]
    );

    let hall = EventRow::new(None, EventKind::Estop, "hall stop").by("ana");
    ok(store.add_event(hall).await);
    ok(store
        .set_meta("estop", Some("{\"latched\":true}".into()))
        .await);
    assert_eq!(
        ok(store.meta("estop").await).as_deref(),
        Some("{\"latched\":true}")
    );
    ok(store.set_meta("estop", None).await);
    assert_eq!(ok(store.meta("estop").await), None);

    // A clock offset noted before a batch is committed with it (or before it).
    store.note_clock_offset("smr8".into(), 0.25);
    assert_eq!(store_batch(store, &[0, 1, 2]).await, Some(2));
    assert_eq!(
        store_batch(store, &[2, 3]).await,
        Some(3),
        "a resent record"
    );
    assert_eq!(
        store_batch(store, &[5, 6]).await,
        Some(3),
        "a gap holds the ack"
    );
    assert_eq!(store_batch(store, &[4]).await, Some(6), "the gap filled");
    let robots = ok(store.robots().await);
    assert_eq!(robots[0].clock_offset_s, Some(0.25));
    assert_eq!(robots[0].role, Some(Role::Leader));
}

/// What a reopened store holds.
async fn still_there(store: &Store) {
    let seqs = stored_seqs(store).await;
    assert_eq!(seqs, [0, 1, 2, 3, 4, 5, 6], "each record once");
    let events = ok(store.events(Some("run-a".into())).await);
    let details: Vec<&str> = events.iter().map(|e| e.detail.as_str()).collect();
    assert_eq!(
        details,
        [
            "stop 0", "stop 1", "stop 2", "stop 3", "stop 5", "stop 6", "stop 4"
        ],
        "an agent's event enters the run's events once, in the order stored"
    );
    let all = ok(store.events(None).await);
    assert_eq!(all.len(), 8);
    assert!(
        all.iter()
            .any(|e| e.run.is_none() && e.by.as_deref() == Some("ana"))
    );
    // The next batch continues from what is stored (the watermark worked out again).
    assert_eq!(store_batch(store, &[7]).await, Some(7));
}

/// A run in `created` with `robots`.
async fn created(store: &Store, id: &str, robots: &[&str]) {
    let run = RunRow {
        id: id.into(),
        order: robots.iter().map(|r| r.to_string()).collect(),
        ..run_row()
    };
    ok(store.insert_run(run).await);
}

async fn start(store: &Store, id: &str, robots: &[&str]) -> Option<Held> {
    let robots = robots.iter().map(|r| r.to_string()).collect();
    ok(store.start_run(id.into(), robots, 10.0).await)
}

fn held(robot: &str, run: &str) -> Option<Held> {
    Some(Held {
        robot: robot.into(),
        run: run.into(),
    })
}

/// A run holds its robots from its start until it is over; a start needing one is refused
/// with the holder and changes nothing (not even the robots it could have had).
async fn holds(store: &Store) {
    created(store, "run-h1", &["hx", "hy"]).await;
    created(store, "run-h2", &["hy", "hz"]).await;
    created(store, "run-h3", &["hz"]).await;
    assert_eq!(start(store, "run-h1", &["hx", "hy"]).await, None);
    assert_eq!(
        start(store, "run-h2", &["hz", "hy"]).await,
        held("hy", "run-h1")
    );
    let h2 = ok(store.run("run-h2".into()).await).map(|r| r.state);
    assert_eq!(
        h2,
        Some(RunState::Created),
        "a refused start changes nothing"
    );
    assert_eq!(
        start(store, "run-h3", &["hz"]).await,
        None,
        "hz was not kept"
    );
    ok(store
        .set_run_state("run-h1".into(), RunState::Finished, 11.0)
        .await);
    assert_eq!(
        start(store, "run-h2", &["hy", "hz"]).await,
        held("hz", "run-h3")
    );
    ok(store
        .set_run_state("run-h3".into(), RunState::Aborted, 12.0)
        .await);
    assert_eq!(start(store, "run-h2", &["hy", "hz"]).await, None);
    let h2 = ok(store.run("run-h2".into()).await).map(|r| (r.state, r.started_at));
    assert_eq!(h2, Some((RunState::Running, Some(10.0))));
    ok(store
        .set_run_state("run-h2".into(), RunState::Finished, 13.0)
        .await);
}

/// Named tokens and sessions: kept as digests, replaced by name, gone when revoked or over.
async fn tokens_and_sessions(store: &Store) {
    use convoy_server::rules::tokens::{Scope, sha256_hex};
    use convoy_server::services::token_book;
    let alice = ok(token_book::add(store, "alice", Scope::Operator).await);
    let agent = ok(token_book::add(
        store,
        "smr8",
        Scope::Agent {
            robot: "smr8".into(),
        },
    )
    .await);
    let rows = ok(store.tokens().await);
    assert_eq!(rows.len(), 2);
    assert!(
        rows.iter()
            .all(|r| r.token_sha256 != alice && r.token_sha256 != agent),
        "no token itself is stored"
    );
    assert!(
        rows.iter()
            .any(|r| r.name == "alice" && r.token_sha256 == sha256_hex(&alice))
    );
    let again = ok(token_book::add(store, "alice", Scope::Viewer).await);
    let named = ok(token_book::load(store).await);
    let a = named.iter().find(|t| t.name == "alice");
    assert_eq!(
        a.map(|t| (&t.scope, t.token_sha256 == sha256_hex(&again))),
        Some((&Scope::Viewer, true))
    );
    ok(token_book::revoke(store, "alice").await);
    assert!(
        token_book::revoke(store, "alice").await.is_err(),
        "revoked twice"
    );
    assert_eq!(ok(token_book::load(store).await).len(), 1);

    ok(store
        .add_session("s1".into(), "ana".into(), 100.0, 10.0, 2)
        .await);
    ok(store
        .add_session("s2".into(), "bo".into(), 20.0, 10.0, 2)
        .await);
    assert_eq!(
        ok(store.session("s1".into(), 50.0).await),
        Some(("ana".to_string(), 100.0))
    );
    assert_eq!(ok(store.session("s2".into(), 50.0).await), None, "over");
    let kept = ok(store
        .add_session("s3".into(), "ana".into(), 110.0, 30.0, 2)
        .await);
    assert!(kept.is_empty(), "two of ana's: {kept:?}");
    let evicted = ok(store
        .add_session("s4".into(), "ana".into(), 120.0, 40.0, 2)
        .await);
    assert_eq!(evicted, ["s1"], "a third ends ana's oldest");
    let listed: Vec<(String, String)> = ok(store.sessions(50.0).await)
        .into_iter()
        .map(|r| (r.id_sha256, r.name))
        .collect();
    assert_eq!(
        listed,
        [
            ("s3".to_string(), "ana".to_string()),
            ("s4".into(), "ana".into())
        ]
    );
    ok(store.remove_session("s3".into()).await);
    assert_eq!(
        ok(store.session("s3".into(), 50.0).await),
        None,
        "logged out"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_of_an_older_convoy_move_from_their_file_into_the_store() {
    use convoy_server::services::token_book;
    let dir = common::temp_dir("store-token-files");
    ok(std::fs::create_dir_all(&dir));
    let file = r#"[{"name":"ana","role":"operator","token":"t-ana"},{"name":"smr8","role":"agent","robot":"smr8","token":"t-smr8"}]"#;
    ok(std::fs::write(dir.join("tokens.json"), file));
    ok(std::fs::write(
        dir.join("agent-tokens.json"),
        r#"{"smr15":"t-smr15","smr8":"t-old"}"#,
    ));
    let store = ok(Store::connect(&StoreUrl::Sqlite(dir.join("convoy.sqlite"))).await);
    assert_eq!(ok(token_book::import_files(&store, &dir).await), 3);
    assert!(!dir.join("tokens.json").exists() && dir.join("tokens.json.imported").exists());
    assert_eq!(ok(token_book::import_files(&store, &dir).await), 0, "once");
    let mut tokens = convoy_server::rules::tokens::Tokens::default();
    tokens.set_named(ok(token_book::load(&store).await));
    assert_eq!(
        tokens.person("t-ana").map(|p| p.name),
        Some("ana".to_string())
    );
    assert_eq!(
        tokens.agent_for("t-smr15"),
        Some(("smr15".into(), "smr15".into()))
    );
    assert_eq!(
        tokens.agent_for("t-smr8"),
        Some(("smr8".into(), "smr8".into()))
    );
    assert_eq!(tokens.agent_for("t-old"), None, "tokens.json's smr8 wins");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run's tally: the ends its robots reported (only ever raised) against the records stored.
async fn record_ends(store: &Store) {
    let ends = |step: Option<u64>, event: Option<u64>| {
        vec![
            StreamEnd {
                stream: StreamKind::Step,
                last_seq: step,
            },
            StreamEnd {
                stream: StreamKind::Event,
                last_seq: event,
            },
        ]
    };
    ok(store
        .put_record_ends("run-e".into(), "smr8".into(), ends(None, Some(5)))
        .await);
    // A lower end later (an agent that restarted with less) changes nothing.
    ok(store
        .put_record_ends("run-e".into(), "smr8".into(), ends(None, Some(2)))
        .await);
    let batch = (0..4).map(event).collect();
    let answer = ok(store
        .queue_records("run-e".into(), "smr8".into(), StreamKind::Event, batch)
        .await);
    assert_eq!(ok(answer.await), Some(3));
    let batch = (0..2).map(event).collect();
    let answer = ok(store
        .queue_records("run-e".into(), "smr15".into(), StreamKind::Event, batch)
        .await);
    assert_eq!(ok(answer.await), Some(1));
    let mut tally = ok(store.record_tally("run-e".into()).await);
    tally.sort_by(|a, b| (&a.robot, a.stream.as_str()).cmp(&(&b.robot, b.stream.as_str())));
    let got: Vec<(&str, StreamKind, Option<u64>, u64)> = tally
        .iter()
        .map(|t| (t.robot.as_str(), t.stream, t.produced, t.stored))
        .collect();
    assert_eq!(
        got,
        [
            ("smr15", StreamKind::Event, None, 2),
            ("smr8", StreamKind::Event, Some(6), 4),
            ("smr8", StreamKind::Step, Some(0), 0),
        ]
    );
}

/// A stream longer than a page reads back whole, and page by page in seq order, each page at
/// most its limit, the last one without a next.
async fn pages(store: &Store) {
    let run = "run-pages".to_string();
    let n = 3 * u64::from(Page::LIMIT) + 7;
    let batch: Vec<SeqRecord> = (0..n).map(event).collect();
    let answer = ok(store
        .queue_records(run.clone(), "smr8".into(), StreamKind::Event, batch)
        .await);
    assert_eq!(ok(answer.await), Some(n - 1));
    let whole = ok(store
        .records(run.clone(), "smr8".into(), StreamKind::Event)
        .await);
    assert_eq!(
        whole.iter().map(|r| r.seq).collect::<Vec<_>>(),
        (0..n).collect::<Vec<_>>()
    );
    let (mut page, mut seen, mut pages) = (Some(Page::first()), Vec::new(), 0);
    while let Some(p) = page {
        let got = ok(store
            .records_page(run.clone(), "smr8".into(), StreamKind::Event, p)
            .await);
        assert!(got.records.len() <= Page::LIMIT as usize);
        seen.extend(got.records.iter().map(|r| r.seq));
        page = got.next;
        pages += 1;
    }
    assert_eq!(seen, (0..n).collect::<Vec<_>>());
    assert_eq!(pages, 4);
    // From the middle on, and nothing past the end.
    let mid = ok(store
        .records_page(
            run.clone(),
            "smr8".into(),
            StreamKind::Event,
            Page::after(n - 3),
        )
        .await);
    assert_eq!(
        mid.records.iter().map(|r| r.seq).collect::<Vec<_>>(),
        [n - 2, n - 1]
    );
    assert_eq!(mid.next, None);
}

/// Named routes: saved once under a name (a second save of it changes nothing), read back by
/// name and in the list, removed.
async fn routes(store: &Store) {
    let row = |name: &str, program: &str| RouteRow {
        name: name.into(),
        program: program.into(),
        saved_s: 1.5,
        saved_by: "ada".into(),
    };
    assert!(ok(store
        .add_route(row("loop", "drive @v0.3 :($drivendist > 1)\nstop\n"))
        .await));
    assert!(
        !ok(store.add_route(row("loop", "stop\n")).await),
        "a name is saved once"
    );
    assert!(ok(store.add_route(row("a-first", "stop\n")).await));
    let loop_row = ok(store.route("loop".into()).await);
    assert_eq!(
        loop_row,
        Some(row("loop", "drive @v0.3 :($drivendist > 1)\nstop\n"))
    );
    let names: Vec<String> = ok(store.routes().await)
        .into_iter()
        .map(|r| r.name)
        .collect();
    assert_eq!(names, ["a-first", "loop"]);
    assert!(ok(store.remove_route("loop".into()).await));
    assert!(!ok(store.remove_route("loop".into()).await));
    assert_eq!(ok(store.route("loop".into()).await), None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sqlite_keeps_what_it_is_given() {
    let dir = common::temp_dir("store-sqlite");
    ok(std::fs::create_dir_all(&dir));
    let url = StoreUrl::Sqlite(dir.join("convoy.sqlite"));
    writes_and_reads(&ok(Store::connect(&url).await)).await;
    still_there(&ok(Store::connect(&url).await)).await;
    holds(&ok(Store::connect(&url).await)).await;
    tokens_and_sessions(&ok(Store::connect(&url).await)).await;
    record_ends(&ok(Store::connect(&url).await)).await;
    pages(&ok(Store::connect(&url).await)).await;
    routes(&ok(Store::connect(&url).await)).await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_keeps_what_it_is_given() {
    let Some(pg) = DevPostgres::start("postgres_keeps_what_it_is_given") else {
        return;
    };
    let url = ok(StoreUrl::parse(&pg.url));
    writes_and_reads(&ok(Store::connect(&url).await)).await;
    // A second server on the same database (a replica) finds the schema in place.
    still_there(&ok(Store::connect(&url).await)).await;
    holds(&ok(Store::connect(&url).await)).await;
    tokens_and_sessions(&ok(Store::connect(&url).await)).await;
    record_ends(&ok(Store::connect(&url).await)).await;
    pages(&ok(Store::connect(&url).await)).await;
    routes(&ok(Store::connect(&url).await)).await;
    // Two replicas starting runs that share a robot at the same moment: one of them starts.
    let (a, b) = (
        ok(Store::connect(&url).await),
        ok(Store::connect(&url).await),
    );
    for i in 0..20 {
        let (ra, rb) = (format!("run-ra{i}"), format!("run-rb{i}"));
        created(&a, &ra, &["r1", "r2"]).await;
        created(&a, &rb, &["r2", "r3"]).await;
        let (sa, sb) = tokio::join!(start(&a, &ra, &["r1", "r2"]), start(&b, &rb, &["r2", "r3"]));
        let winner = match (&sa, &sb) {
            (None, Some(h)) => {
                assert_eq!(
                    h,
                    &Held {
                        robot: "r2".into(),
                        run: ra.clone()
                    }
                );
                ra
            }
            (Some(h), None) => {
                assert_eq!(
                    h,
                    &Held {
                        robot: "r2".into(),
                        run: rb.clone()
                    }
                );
                rb
            }
            _ => panic!("round {i}: both or neither started: {sa:?} {sb:?}"),
        };
        ok(a.set_run_state(winner, RunState::Finished, 20.0).await);
    }
}

/// Queues a batch of `seqs` again and again until it is stored (each failure a storage
/// failure the store names), within 30 s.
async fn store_until_stored(store: &Store, seqs: &[u64]) -> Option<u64> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        let batch = seqs.iter().map(|&s| event(s)).collect();
        let answer = ok(store
            .queue_records("run-a".into(), "smr8".into(), StreamKind::Event, batch)
            .await);
        match answer.await {
            Ok(upto) => return upto,
            Err(e) => assert!(
                convoy_server::store::unwritable(&e).is_some(),
                "a failure of the store's own: {e}"
            ),
        }
        assert!(
            std::time::Instant::now() < deadline,
            "not stored within 30 s"
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_away_is_said_and_written_again_when_back() {
    let Some(pg) = DevPostgres::start("postgres_away_is_said_and_written_again_when_back") else {
        return;
    };
    let store = ok(Store::connect(&ok(StoreUrl::parse(&pg.url))).await);
    ok(store.insert_run(run_row()).await);
    assert_eq!(store_batch(&store, &[0, 1]).await, Some(1));

    pg.control("down");
    let batch = vec![event(2), event(3)];
    let answer = ok(store
        .queue_records("run-a".into(), "smr8".into(), StreamKind::Event, batch)
        .await);
    let failed = answer
        .await
        .err()
        .unwrap_or_else(|| panic!("stored with the database down"));
    assert_eq!(
        convoy_server::store::unwritable(&failed),
        Some("database unreachable")
    );
    let away = store
        .degraded()
        .unwrap_or_else(|| panic!("the store does not say it is away"));
    assert_eq!(away.reason, "database unreachable");
    assert!(store.runs().await.is_err(), "a read fails, and says so");

    pg.control("up");
    assert_eq!(store_until_stored(&store, &[2, 3]).await, Some(3));
    assert!(store.degraded().is_none(), "written again: no longer away");
    assert_eq!(
        ok(store.runs().await).len(),
        1,
        "the API's connection is made again"
    );

    // A restart between two writes: the connections are made again.
    pg.control("restart");
    assert_eq!(store_until_stored(&store, &[4]).await, Some(4));
    let seqs = stored_seqs(&store).await;
    assert_eq!(seqs, [0, 1, 2, 3, 4], "each record once");
}
