//! The dashboard in a real headless Chromium against `convoy demo`, driven through WebDriver
//! (fantoccini and Debian's chromedriver) with real clicks and keys: sign in, the hall's walls
//! and route before the start, start a convoy and see four robots move at a fixed map scale, a
//! plot's cursor value, push a parameter with its unit and range shown and see every
//! acknowledgement, the diff of two versions, a parameter file exported and imported, E-STOP
//! latched with every robot's confirmation until cleared, logs.zip by cookie, two runs
//! compared, a replay; the page at 400 px without sideways scrolling, and no token in any URL
//! the browser requested (Chromium's own network log). Screenshots at 1440 and 400 px go to
//! `target/browser-test/`. Skips (and says so) only when no Chromium exists and CI is unset.

use crate::common;

use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder, Locator};
use hyper_util::client::legacy::connect::HttpConnector;
use serde_json::{Value, json};

const CHROMEDRIVER: &str = "/usr/bin/chromedriver";

const CHROMIUM_CANDIDATES: [&str; 3] = [
    "/usr/bin/chromium",
    "/usr/bin/chromium-browser",
    "/usr/bin/google-chrome",
];

fn chromium() -> Option<PathBuf> {
    std::env::var_os("CHROMIUM")
        .map(PathBuf::from)
        .into_iter()
        .chain(CHROMIUM_CANDIDATES.iter().map(PathBuf::from))
        .find(|p| p.exists())
}

/// Kills the child when dropped (a failing assertion must not leave processes behind).
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A process group (chromedriver and the Chromium it starts), killed whole when dropped, so a
/// failing test leaves no browser behind.
struct GroupReaper(Child);

impl Drop for GroupReaper {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = Command::new("kill").args(["-KILL", "--", &group]).status();
        let _ = self.0.wait();
    }
}

fn start_demo(port: u16, data: &Path) -> (Reaper, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "demo",
            "--port",
            &port.to_string(),
            "--token",
            "browser-token",
            "--time-scale",
            "1",
            "--data",
        ])
        .arg(data)
        .stdout(Stdio::piped())
        // Its log beside its data: the simulated hall's contacts are counted in it.
        .stderr(
            std::fs::File::create(data.with_file_name("demo.log"))
                .map_or_else(|_| Stdio::null(), Into::into),
        )
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let reaper = Reaper(child);
    let url = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .find_map(|l| l.strip_prefix("dashboard: ").map(str::to_string))
        .unwrap_or_else(|| panic!("demo printed no dashboard URL"));
    (reaper, url)
}

/// Debian's chromedriver on a free port, once it answers.
async fn start_chromedriver() -> (GroupReaper, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(CHROMEDRIVER)
        .arg(format!("--port={port}"))
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{CHROMEDRIVER}: {e}"));
    let reaper = GroupReaper(child);
    let up = tokio::time::timeout(Duration::from_secs(30), async {
        while tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .is_err()
        {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await;
    assert!(up.is_ok(), "chromedriver did not listen on {port}");
    (reaper, format!("http://127.0.0.1:{port}"))
}

/// A WebDriver session in headless Chromium, downloads going to `downloads`.
async fn open_browser(exe: &Path, webdriver: &str, profile: &Path, downloads: &Path) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": exe.display().to_string(),
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--disable-extensions",
                "--window-size=1440,1800",
                format!("--user-data-dir={}", profile.display()),
                format!("--log-net-log={}", profile.with_extension("netlog.json").display()),
            ],
            "prefs": {
                "download.default_directory": downloads.display().to_string(),
                "download.prompt_for_download": false,
            },
        }),
    );
    ClientBuilder::new(HttpConnector::new())
        .capabilities(caps)
        .connect(webdriver)
        .await
        .unwrap_or_else(|e| panic!("WebDriver session: {e}"))
}

/// The page, driven as a user would (clicks and keys through WebDriver), with JS for reading.
struct Page {
    c: Client,
}

impl Page {
    /// Evaluates a JS expression in the page and returns its JSON value.
    async fn eval(&self, expr: &str) -> Value {
        self.c
            .execute(&format!("return ({expr});"), vec![])
            .await
            .unwrap_or_else(|e| panic!("{expr}: {e}"))
    }

    /// Waits until `expr` is true; panics with `what` after `secs`.
    async fn wait_for(&self, expr: &str, secs: u64, what: &str) {
        let until = Instant::now() + Duration::from_secs(secs);
        while self.eval(expr).await != json!(true) {
            assert!(
                Instant::now() < until,
                "timed out waiting for {what} ({expr})"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// A real click on the element, scrolled to the middle of the view first (the page's
    /// sticky header would take a click at the top). An element the page replaced between
    /// finding and clicking is found again, as a user's click would land on the new one.
    async fn click(&self, selector: &str) {
        let mut last_error = String::new();
        for _ in 0..3 {
            let e = self
                .c
                .find(Locator::Css(selector))
                .await
                .unwrap_or_else(|e| panic!("nothing to click at {selector}: {e}"));
            let arg = serde_json::to_value(&e).unwrap_or_default();
            let clicked = match self
                .c
                .execute("arguments[0].scrollIntoView({block: 'center'});", vec![arg])
                .await
            {
                Ok(_) => e.click().await,
                Err(err) => Err(err),
            };
            match clicked {
                Ok(()) => return,
                Err(err) if err.to_string().contains("stale element") => {
                    last_error = err.to_string()
                }
                Err(err) => panic!("click {selector}: {err}"),
            }
        }
        panic!("click {selector}: {last_error}");
    }

    /// Replaces an input's text by typing, as a user does: click into it, select what is
    /// there, type over it.
    async fn type_into(&self, selector: &str, text: &str) {
        self.click(selector).await;
        let e = self
            .c
            .find(Locator::Css(selector))
            .await
            .unwrap_or_else(|e| panic!("no {selector}: {e}"));
        e.clear()
            .await
            .unwrap_or_else(|e| panic!("clear {selector}: {e}"));
        e.send_keys(text)
            .await
            .unwrap_or_else(|e| panic!("type into {selector}: {e}"));
    }

    /// Presses a key on whatever has the focus.
    async fn key(&self, key: Key) {
        self.c
            .active_element()
            .await
            .unwrap_or_else(|e| panic!("no focused element: {e}"))
            .send_keys(&char::from(key).to_string())
            .await
            .unwrap_or_else(|e| panic!("key: {e}"));
    }

    /// Screenshots at 1440 and 400 px wide (`NAME-1440.png`, `NAME-400.png`); at 400 px the
    /// page must not scroll sideways.
    async fn shots(&self, dir: &Path, name: &str, section: &str) {
        for width in [1440, 400] {
            self.c
                .set_window_size(width, 1800)
                .await
                .unwrap_or_else(|e| panic!("window size: {e}"));
            self.wait_for(
                &format!("window.innerWidth <= {width}"),
                10,
                "the window to resize",
            )
            .await;
            // The page has laid itself out again: every plot fits its frame (they resize on
            // the next redraw).
            self.wait_for(
                "[...document.querySelectorAll('.uplot')].every(u => u.offsetWidth <= u.parentElement.clientWidth + 1)",
                10,
                "the plots to fit the new width",
            )
            .await;
            // The section at the top, below the sticky header (and the banner, if any).
            self.eval(&format!(
                "(() => {{ const e = document.querySelector('{section}'), top = e.getBoundingClientRect().top + window.scrollY; \
                 const over = document.querySelector('header').offsetHeight + (document.getElementById('estopbanner').hidden ? 0 : document.getElementById('estopbanner').offsetHeight); \
                 window.scrollTo(0, Math.max(0, top - over - 8)); return true; }})()"
            ))
            .await;
            let fits = self
                .eval("document.documentElement.scrollWidth <= window.innerWidth")
                .await;
            let sizes = self
                .eval("[document.documentElement.scrollWidth, window.innerWidth]")
                .await;
            assert_eq!(
                fits,
                json!(true),
                "{name} at {width} px scrolls sideways: {sizes}"
            );
            self.screenshot(&dir.join(format!("{name}-{width}.png")))
                .await;
        }
        self.c
            .set_window_size(1440, 1800)
            .await
            .unwrap_or_else(|e| panic!("window size: {e}"));
    }

    async fn screenshot(&self, path: &Path) {
        let png = self
            .c
            .screenshot()
            .await
            .unwrap_or_else(|e| panic!("screenshot: {e}"));
        assert!(png.starts_with(b"\x89PNG"), "screenshot is a PNG");
        std::fs::write(path, png).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

/// "Create and start" pressed: the run's id once the page says it runs.
async fn create_and_start(page: &Page, what: &str) -> String {
    page.click("#create").await;
    page.wait_for(
        "document.getElementById('message').textContent.includes('running')",
        15,
        &format!("{what} to start"),
    )
    .await;
    page.eval("document.getElementById('message').textContent.split(' ')[1]")
        .await
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// A key held down (`down`) or let up, as a user's keyboard does it.
async fn key_action(page: &Page, key: Key, down: bool) {
    use fantoccini::actions::{InputSource, KeyAction, KeyActions};
    let value = char::from(key);
    let action = if down {
        KeyAction::Down { value }
    } else {
        KeyAction::Up { value }
    };
    page.c
        .perform_actions(KeyActions::new("keyboard".into()).then(action))
        .await
        .unwrap_or_else(|e| panic!("key {}: {e}", if down { "down" } else { "up" }));
}

/// The `hand` events of run `id` that `detail` begins, with the agent's time of each.
fn hand_stops(port: u16, id: &str, detail: &str) -> Vec<f64> {
    let (_, body) = common::demo::get(
        port,
        &format!("/api/runs/{id}/events.jsonl"),
        TOKEN,
        "GET",
        "",
    );
    body.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|e| {
            e["kind"] == "hand" && e["detail"].as_str().is_some_and(|d| d.starts_with(detail))
        })
        .filter_map(|e| e["t"].as_f64())
        .collect()
}

/// Waits (30 s at most) for a `hand` stop of run `id` after Unix time `after_s`; its time.
async fn stop_after(port: u16, id: &str, detail: &str, after_s: f64) -> f64 {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let found = tokio::task::block_in_place(|| hand_stops(port, id, detail));
        if let Some(t) = found.into_iter().find(|&t| t >= after_s) {
            return t;
        }
        assert!(
            Instant::now() < until,
            "no `{detail}` event after {after_s}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Step 8: a run driven by hand. The operator takes the controls and holds the up arrow for
/// 10 s, the left arrow too from 5 s to 8 s (a turn): the three followers track most of the
/// time. Letting go stops the leader: zero commanded under 0.35 s after the key-up, by the
/// agent's record. Then the page is closed with the key held: stopped within 0.5 s.
async fn the_leader_is_driven_by_hand(page: &Page, port: u16, shots: &Path) -> String {
    page.eval(
        "(() => { const s = document.getElementById('route'); s.value = 'hand'; s.dispatchEvent(new Event('change')); return true; })()",
    )
    .await;
    let run_id = create_and_start(page, "the hand-driven run").await;
    page.wait_for(
        "!document.getElementById('drive').hidden",
        15,
        "the drive panel",
    )
    .await;
    page.click("#takecontrols").await;
    page.wait_for(
        "document.getElementById('drive').dataset.state === 'mine' && document.getElementById('driver').textContent.includes('you')",
        15,
        "the controls taken",
    )
    .await;
    page.shots(shots, "drive", "#drive").await;
    key_action(page, Key::Up, true).await;
    let began = Instant::now();
    let states = format!(
        "{ROWS}.filter(r => r.dataset.robot !== 'smr11').map(r => r.querySelector('.c-state').textContent)"
    );
    let (mut tracking, mut samples, mut turning) = (0, 0, false);
    while began.elapsed() < Duration::from_secs(10) {
        let t = began.elapsed().as_secs_f64();
        if !turning && (5.0..8.0).contains(&t) {
            key_action(page, Key::Left, true).await;
            turning = true;
        } else if turning && t >= 8.0 {
            key_action(page, Key::Left, false).await;
            turning = false;
        }
        if let Some(s) = page.eval(&states).await.as_array() {
            samples += s.len();
            tracking += s.iter().filter(|v| *v == "tracking").count();
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    if turning {
        key_action(page, Key::Left, false).await;
    }
    key_action(page, Key::Up, false).await;
    let keyup_s = page
        .eval("Number(document.getElementById('drive').dataset.keyup)")
        .await
        .as_f64()
        .unwrap_or_default();
    assert!(keyup_s > 0.0, "the page saw no key-up");
    assert!(
        tracking * 2 > samples,
        "followers tracking {tracking} of {samples} samples"
    );
    let stopped_s = stop_after(port, &run_id, "stopped by the operator", keyup_s).await;
    let release_ms = (stopped_s - keyup_s) * 1000.0;
    assert!(
        release_ms < 350.0,
        "zero commanded {release_ms:.0} ms after the key-up"
    );
    let latency = key_to_wheels(page, port, &run_id).await;
    // Held again, and the page closed with the key down.
    key_action(page, Key::Up, true).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let closed_s = convoy_proto::clock::unix_now_s();
    page.c
        .goto("about:blank")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let _ = page.c.release_actions().await;
    let stopped_s = stop_after(port, &run_id, "stopped by", closed_s).await;
    let close_ms = (stopped_s - closed_s) * 1000.0;
    assert!(
        close_ms < 500.0,
        "stopped {close_ms:.0} ms after the page closed"
    );
    let (st, _) = common::demo::get(port, &format!("/api/runs/{run_id}/stop"), TOKEN, "POST", "");
    assert_eq!(st, 200);
    format!(
        "driven by hand: followers tracking {tracking} of {samples} samples, zero commanded {release_ms:.0} ms after the key-up, stopped {close_ms:.0} ms after the page closed; {latency}"
    )
}

/// The hand-driven run's path saved from the runs table under the name the prompt asks for:
/// it is then among the routes to choose, or the page says why the route check refused it.
async fn the_driven_path_is_saved(page: &Page) {
    page.wait_for(
        "document.querySelector('#runlist button.saveroute') !== null",
        30,
        "the hand-driven run's save-as-route button",
    )
    .await;
    page.eval("(window.prompt = () => 'driven-in-the-browser', true)")
        .await;
    page.click("#runlist button.saveroute").await;
    let listed = "[...document.querySelectorAll('#savedroutes option')].some((o) => o.value === 'saved:driven-in-the-browser')";
    page.wait_for(
        &format!("{listed} || document.getElementById('message').classList.contains('bad')"),
        30,
        "the driven path saved, or refused",
    )
    .await;
    let said = page
        .eval("document.getElementById('message').textContent")
        .await;
    let said = said.as_str().unwrap_or_default();
    // This drive ends by the wall beside the start line: the route check may refuse it, and
    // then says so (tests/e2e/hand.rs saves a driven path; here the button is what is tried).
    assert!(
        page.eval(listed).await == true || said.contains("does not fit the hall"),
        "neither saved nor refused by the route check: {said}"
    );
    println!("save as route: {said}");
}

/// Key presses timed until the leader's wheels: 30 presses of the up arrow (held 0.25 s, let
/// go 0.25 s), each from the page's key event (its own time stamp) to the agent's record of
/// the wheel command that set the leader going; p99 under 100 ms. Both clocks are this
/// machine's.
async fn key_to_wheels(page: &Page, port: u16, run_id: &str) -> String {
    const PRESSES: usize = 30;
    let mut downs = Vec::new();
    for _ in 0..PRESSES {
        key_action(page, Key::Up, true).await;
        tokio::time::sleep(Duration::from_millis(250)).await;
        key_action(page, Key::Up, false).await;
        let down = page
            .eval("Number(document.getElementById('drive').dataset.keydown)")
            .await
            .as_f64()
            .unwrap_or_default();
        downs.push(down);
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let last = downs.last().copied().unwrap_or_default();
    let _ = stop_after(port, run_id, "started by", last).await;
    let starts = tokio::task::block_in_place(|| hand_stops(port, run_id, "started by"));
    let mut ms: Vec<f64> = downs
        .iter()
        .map(|&d| {
            let t = starts.iter().copied().find(|&t| t >= d);
            let t = t.unwrap_or_else(|| panic!("no start after the key-down at {d}"));
            (t - d) * 1000.0
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    // Nearest rank: of 30, the p99 is the slowest.
    let at = |p: f64| ms[((p * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
    let (p50, p99) = (at(0.5), at(0.99));
    assert!(p99 < 100.0, "key to wheels p99 {p99:.1} ms: {ms:?}");
    format!(
        "key to wheels over {PRESSES} presses: p50 {p50:.1} ms, p99 {p99:.1} ms (min {:.1})",
        ms[0]
    )
}

/// Each file in a zip with its line count (newlines, for run.mcap too); None while the file is
/// missing or incomplete.
fn zip_names(path: &Path) -> Option<Vec<(String, usize)>> {
    let file = std::fs::File::open(path).ok()?;
    let mut z = zip::ZipArchive::new(file).ok()?;
    (0..z.len())
        .map(|i| {
            let mut f = z.by_index(i).ok()?;
            let mut bytes = Vec::new();
            f.read_to_end(&mut bytes).ok()?;
            Some((
                f.name().map(|n| n.to_string()).unwrap_or_default(),
                bytes.iter().filter(|b| **b == b'\n').count(),
            ))
        })
        .collect()
}

const ROWS: &str = "[...document.querySelectorAll('#robotrows tr')]";
const ROBOTS: [&str; 4] = ["smr11", "smr8", "smr15", "smr6"];
const TOKEN: &str = "browser-token";

/// Step 1: sign in with the token typed into the form (so it is in no URL); the URL the demo
/// printed signs in from its fragment too. Four robots online; the hall's walls and the route
/// drawn before any run; the map's scale.
async fn signed_in_and_live(page: &Page, url: &str) -> String {
    let base = url.split('#').next().unwrap_or(url).to_string();
    page.c
        .goto(&base)
        .await
        .unwrap_or_else(|e| panic!("{base}: {e}"));
    page.wait_for(
        "!document.getElementById('login').hidden",
        15,
        "the sign-in form",
    )
    .await;
    page.type_into("#logintoken", "wrong").await;
    page.click("#loginform button[type=submit]").await;
    page.wait_for(
        "document.getElementById('loginerror').textContent.includes('refused')",
        10,
        "a wrong token refused",
    )
    .await;
    page.type_into("#logintoken", TOKEN).await;
    page.click("#loginform button[type=submit]").await;
    page.wait_for(
        "document.getElementById('whoami').textContent.includes('admin')",
        15,
        "signed in",
    )
    .await;
    page.wait_for(
        &format!("{ROWS}.length === 4 && {ROWS}.every(r => r.querySelector('.c-link').textContent.endsWith(' s'))"),
        30,
        "four robots in the table with their link age",
    )
    .await;
    page.wait_for(
        "document.getElementById('order').value === 'smr11,smr8,smr15,smr6'",
        10,
        "the thesis order",
    )
    .await;
    let map = "document.getElementById('map').dataset";
    page.wait_for(
        &format!("Number({map}.walls) > 5 && Number({map}.plan) > 100"),
        10,
        "the walls and the route on the map before the start",
    )
    .await;
    page.eval(&format!("{map}.scale"))
        .await
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// The live plots keep a sensible floor (speed 0-0.5 m/s, gap 0-1 m: a plot of zeros does not
/// autoscale to nonsense) and show the last 30 s at most.
async fn plots_keep_their_floors(page: &Page) {
    page.wait_for(
        "(() => { const s = JSON.parse(document.getElementById('speedplot').dataset.yrange || '[]'), \
                  g = JSON.parse(document.getElementById('gapplot').dataset.yrange || '[]'); \
                  return s[0] <= 0 && s[1] >= 0.5 && s[1] < 1.5 && g[0] <= 0 && g[1] >= 1 && g[1] < 3; })()",
        10,
        "the plots' floors (speed 0-0.5 m/s, gap 0-1 m)",
    )
    .await;
    let span = page
        .eval("Number(document.getElementById('speedplot').dataset.xspan)")
        .await;
    assert!(
        span.as_f64().is_some_and(|s| s > 0.5 && s <= 30.5),
        "the speed plot spans {span} s"
    );
}

/// A pointer event on the map at world point (x, y) m.
fn map_pointer(kind: &str, x: f64, y: f64, shift: bool) -> String {
    format!(
        "(() => {{ const c = document.getElementById('map'), v = JSON.parse(c.dataset.view), r = c.getBoundingClientRect(); \
           const px = r.left + c.clientWidth / 2 + ({x} - v.cx) * v.scale, py = r.top + c.clientHeight / 2 - ({y} - v.cy) * v.scale; \
           c.dispatchEvent(new PointerEvent('{kind}', {{clientX: px, clientY: py, pointerId: 7, shiftKey: {shift}, bubbles: true}})); return true; }})()"
    )
}

/// A click on the map at world point (x, y) m.
async fn click_on_map(page: &Page, x: f64, y: f64, shift: bool) {
    page.eval(&map_pointer("pointerdown", x, y, shift)).await;
    page.eval(&map_pointer("pointerup", x, y, shift)).await;
}

/// A drag on the map from one world point to another, through the middle.
async fn drag_on_map(page: &Page, from: (f64, f64), to: (f64, f64)) {
    let mid = ((from.0 + to.0) / 2.0, (from.1 + to.1) / 2.0);
    page.eval(&map_pointer("pointerdown", from.0, from.1, false))
        .await;
    for (x, y) in [mid, to] {
        page.eval(&map_pointer("pointermove", x, y, false)).await;
    }
    page.eval(&map_pointer("pointerup", to.0, to.1, false))
        .await;
}

/// Step 1b: draw a route of five waypoints on the map: the server's plan is drawn with its
/// length; dragging waypoint 4 beyond a wall is refused naming the segment; moved back in, it
/// is accepted, and a shift-click deletes a waypoint. The route select goes back to the thesis.
async fn a_route_is_drawn(page: &Page) {
    page.eval(
        "(() => { const s = document.getElementById('route'); s.value = 'draw'; s.dispatchEvent(new Event('change')); return true; })()",
    )
    .await;
    page.wait_for(
        "document.getElementById('map').dataset.view !== undefined",
        10,
        "the map's view",
    )
    .await;
    for (x, y) in [(2.0, 0.0), (3.0, 1.0), (3.0, 2.5), (1.5, 3.2), (0.0, 2.5)] {
        click_on_map(page, x, y, false).await;
    }
    let info = "document.getElementById('drawinfo')";
    page.wait_for(
        &format!("{info}.dataset.state === 'ok' && {info}.textContent.startsWith('5 waypoints') && Number({info}.dataset.length) > 7.5"),
        10,
        "the drawn route's plan",
    )
    .await;
    page.wait_for(
        "Number(document.getElementById('map').dataset.waypoints) === 5",
        5,
        "5 waypoints on the map",
    )
    .await;
    drag_on_map(page, (1.5, 3.2), (1.5, 6.0)).await;
    page.wait_for(
        &format!("{info}.dataset.state === 'refused' && {info}.textContent.includes('segment 4 (waypoint 3 to waypoint 4)')"),
        10,
        "the route through the wall refused, naming the segment",
    )
    .await;
    drag_on_map(page, (1.5, 6.0), (1.5, 3.8)).await;
    page.wait_for(
        &format!("{info}.dataset.state === 'ok'"),
        10,
        "the moved route accepted",
    )
    .await;
    page.wait_for(
        "!document.getElementById('drawsmr').hidden && document.getElementById('drawsmr').href.startsWith('blob:')",
        5,
        "the .smr download",
    )
    .await;
    click_on_map(page, 0.0, 2.5, true).await;
    page.wait_for(
        &format!("{info}.textContent.startsWith('4 waypoints')"),
        10,
        "a waypoint deleted",
    )
    .await;
    // Saved by name: listed under Route, with its .smr.
    page.type_into("#drawname", "browser-loop").await;
    page.click("#drawsave").await;
    page.wait_for(
        "document.getElementById('message').textContent.startsWith('route browser-loop saved')",
        10,
        "the route saved",
    )
    .await;
    page.wait_for(
        "[...document.querySelectorAll('#savedroutes option')].some(o => o.value === 'saved:browser-loop')",
        10,
        "the saved route listed",
    )
    .await;
    page.eval(
        "(() => { const s = document.getElementById('route'); s.value = 'thesis'; s.dispatchEvent(new Event('change')); return true; })()",
    )
    .await;
}

/// Step 2: start a convoy: four robots move on the map, the followers use the relayed speed,
/// target points and beams show; over 30 s of driving the map's scale does not change; a
/// cursor on the gap plot shows values. The run's id.
async fn convoy_drives(page: &Page, scale: &str, shots: &Path) -> String {
    let run_id = create_and_start(page, "the run").await;
    let driving_since = Instant::now();
    let poses_at = "JSON.parse(document.getElementById('map').dataset.poses || '{}')";
    page.wait_for(
        &format!("Object.keys({poses_at}).length === 4"),
        15,
        "four robots on the map",
    )
    .await;
    let start = page.eval(poses_at).await;
    page.wait_for(
        &format!(
            "(() => {{ const s = {start}, now = {poses_at}; return ['smr11','smr8','smr15','smr6'].every(id => now[id] && Math.hypot(now[id].x - s[id].x, now[id].y - s[id].y) > 0.3); }})()"
        ),
        60,
        "all four robots to move 0.3 m on the map",
    )
    .await;
    page.wait_for(
        &format!("{ROWS}.every(r => Number(r.dataset.speed) > 0.05)"),
        20,
        "all four rows to show speed",
    )
    .await;
    // v2 followers use the speed the server relays from the robot ahead, and say so (on a
    // starved machine a relay can come late: each row must show it in use at some point).
    let relaying = format!(
        "{ROWS}.filter(r => r.querySelector('.c-relay').textContent === 'relayed').map(r => r.dataset.robot)"
    );
    let mut seen = std::collections::BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(30);
    while seen.len() < 3 {
        if let Some(ids) = page.eval(&relaying).await.as_array() {
            seen.extend(ids.iter().filter_map(|v| v.as_str().map(String::from)));
        }
        assert!(
            Instant::now() < until,
            "followers showing the relayed speed in use: {seen:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    page.wait_for(
        "Number(document.getElementById('map').dataset.targets) === 3",
        10,
        "three target points",
    )
    .await;
    page.click("#beams").await;
    page.wait_for(
        "Number(document.getElementById('map').dataset.beams) === 3",
        10,
        "three followers' LiDAR beams",
    )
    .await;
    // Labels never cover a robot.
    let clear = page
        .eval("(() => { const d = document.getElementById('map').dataset, ls = JSON.parse(d.labels), bs = JSON.parse(d.bodies); \
               return ls.length === 4 && ls.every(l => bs.every(b => !(l[0] < b[2] && b[0] < l[2] && l[1] < b[3] && b[1] < l[3]))); })()")
        .await;
    assert_eq!(clear, json!(true), "a label covers a robot");
    page.shots(shots, "live", "#live").await;
    page.click("#beams").await;
    // A cursor on the gap plot: the legend shows each series' value there.
    page.click("#gapplot .u-over").await;
    page.wait_for(
        "[...document.querySelectorAll('#gapplot .u-legend .u-series .u-value')].some(v => /^\\d+\\.\\d{3}$/.test(v.textContent))",
        10,
        "a value under the plot's cursor",
    )
    .await;
    plots_keep_their_floors(page).await;
    // 30 s of driving, the view's scale unchanged.
    let left = Duration::from_secs(30).saturating_sub(driving_since.elapsed());
    tokio::time::sleep(left).await;
    let now = page
        .eval("document.getElementById('map').dataset.scale")
        .await;
    assert_eq!(now, json!(scale), "the map's scale changed while driving");
    run_id
}

/// Step 3: the form gives v2.time_headway_s's unit and range; a change pushed to all is
/// acknowledged by every robot; versions 1 and 2 are diffed; the set is exported, changed as a
/// file, imported and pushed; an invalid value is refused beside its field.
async fn parameters_are_pushed(page: &Page, shots: &Path, downloads: &Path) -> String {
    let headway = "#paramform .field[data-field='v2.time_headway_s']";
    page.wait_for(
        &format!("!!document.querySelector(\"{headway}\")"),
        10,
        "the parameter form",
    )
    .await;
    let hint = page
        .eval(&format!(
            "document.querySelector(\"{headway}\").textContent"
        ))
        .await;
    let hint = hint.as_str().unwrap_or_default();
    assert!(
        hint.contains("[0, 5] s") && hint.contains("Time headway"),
        "unit and range: {hint}"
    );
    let field = "#paramform input[name=desired_distance_m]";
    page.type_into(field, "0.55").await;
    page.click("#push").await;
    page.wait_for(
        "document.getElementById('pushresult').textContent.startsWith('pushed as version 2')",
        10,
        "the push to be accepted",
    )
    .await;
    page.wait_for(
        "document.querySelectorAll('#acks .ack').length === 4 && [...document.querySelectorAll('#acks .ack')].every(a => a.dataset.acked === 'true')",
        20,
        "every robot to acknowledge",
    )
    .await;
    let acks = page
        .eval("document.getElementById('acks').textContent")
        .await;
    // The diff between versions 1 and 2 names the field and both values.
    page.eval("(() => { for (const [id, v] of [['diffa', '1'], ['diffb', '2']]) { const s = document.getElementById(id); s.value = v; s.dispatchEvent(new Event('change')); } return true; })()")
        .await;
    page.wait_for(
        "(() => { const r = document.querySelector('#difftable tr[data-field=desired_distance_m]'); return !!r && r.textContent.includes('0.385') && r.textContent.includes('0.55'); })()",
        10,
        "the diff of versions 1 and 2",
    )
    .await;
    // Export, change the file, import it, push it.
    page.click("#export").await;
    let exported = wait_file(downloads, "params-", 20).await;
    let mut set: Value =
        serde_json::from_str(&std::fs::read_to_string(&exported).unwrap_or_default())
            .unwrap_or_else(|e| panic!("{}: {e}", exported.display()));
    assert_eq!(
        set["desired_distance_m"],
        json!(0.55),
        "the export is version 2"
    );
    set["v2"]["time_headway_s"] = json!(0.6);
    let import = downloads.join("edited.json");
    std::fs::write(&import, set.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let input = page
        .c
        .find(Locator::Css("#import"))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    input
        .send_keys(&import.display().to_string())
        .await
        .unwrap_or_else(|e| panic!("import: {e}"));
    page.wait_for(
        "document.getElementById('pushresult').textContent.includes('1 field(s) differ')",
        10,
        "the imported file to fill the form",
    )
    .await;
    page.click("#push").await;
    page.wait_for(
        "document.getElementById('pushresult').textContent.startsWith('pushed as version 3')",
        10,
        "the imported set pushed",
    )
    .await;
    page.shots(shots, "params", "#params").await;
    page.type_into(field, "-3").await;
    page.click("#push").await;
    page.wait_for(
        "(document.querySelector('#paramform .field[data-field=desired_distance_m] .fielderror') || {}).textContent === 'desired_distance_m: -3 is outside [0.05, 5] m'",
        10,
        "the range message beside the field",
    )
    .await;
    page.click("#revert").await;
    acks.as_str().unwrap_or_default().to_string()
}

/// The first file in `dir` whose name starts with `prefix`, once complete.
async fn wait_file(dir: &Path, prefix: &str, secs: u64) -> PathBuf {
    let until = Instant::now() + Duration::from_secs(secs);
    loop {
        let found = std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .find(|p| {
                let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
                name.starts_with(prefix) && name.ends_with(".json")
            });
        if let Some(p) =
            found.filter(|p| std::fs::read_to_string(p).is_ok_and(|t| t.ends_with("}\n")))
        {
            return p;
        }
        assert!(
            Instant::now() < until,
            "no {prefix}* downloaded in {}",
            dir.display()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Step 4: E-STOP by the Escape key: the banner stays with each robot's confirmation; the
/// button does the same; a start is refused until an operator clears it; cleared, the banner
/// goes; the robots go back to the start line and a run starts again. What the page said.
async fn estop_latches_until_cleared(page: &Page, shots: &Path) -> String {
    let sent = "document.getElementById('message').textContent.startsWith('E-STOP sent to')";
    page.key(Key::Escape).await;
    page.wait_for(sent, 10, "the e-stop to be sent").await;
    let said = page
        .eval("document.getElementById('message').textContent")
        .await;
    page.wait_for(
        "!document.getElementById('estopbanner').hidden && document.querySelectorAll('#estoprobots li[data-confirmed=true]').length === 4",
        15,
        "the banner with all four robots' confirmations",
    )
    .await;
    let banner = page
        .eval("document.getElementById('estopwhat').textContent")
        .await;
    assert!(
        banner
            .as_str()
            .is_some_and(|b| b.contains("from the key") && b.contains("4/4")),
        "{banner}"
    );
    page.wait_for(
        &format!("{ROWS}.every(r => Math.abs(Number(r.dataset.speed)) < 0.005)"),
        10,
        "every robot to stop",
    )
    .await;
    page.eval("(document.getElementById('message').textContent = '', true)")
        .await;
    page.click("#estop").await;
    page.wait_for(sent, 10, "the button's e-stop to be sent")
        .await;
    page.shots(shots, "estopped", "#live").await;
    // The reload keeps the banner: the latch is the server's.
    page.c
        .refresh()
        .await
        .unwrap_or_else(|e| panic!("reload: {e}"));
    page.wait_for(
        "!document.getElementById('estopbanner').hidden",
        15,
        "the banner after a reload",
    )
    .await;
    page.wait_for(
        "!document.getElementById('simreset').hidden",
        10,
        "the start-line button",
    )
    .await;
    page.click("#create").await;
    page.wait_for(
        "document.getElementById('message').textContent.startsWith('start refused') && document.getElementById('message').textContent.includes('e-stop')",
        10,
        "the start refused while e-stopped",
    )
    .await;
    page.click("#clearestop").await;
    page.wait_for(
        "document.getElementById('estopbanner').hidden",
        10,
        "the banner to go",
    )
    .await;
    page.click("#simreset").await;
    page.wait_for(
        "document.getElementById('message').textContent === 'robots are back on the start line'",
        10,
        "the robots to be back on the start line",
    )
    .await;
    page.click("#create").await;
    page.wait_for(
        "document.getElementById('message').textContent.includes('running')",
        15,
        "the run to start again once cleared",
    )
    .await;
    page.wait_for(
        &format!("{ROWS}.every(r => Number(r.dataset.speed) > 0.05)"),
        30,
        "the robots to drive again",
    )
    .await;
    page.click("#stop").await;
    page.wait_for(
        "document.getElementById('message').textContent.includes('stopped')",
        10,
        "the second run stopped",
    )
    .await;
    said.as_str().unwrap_or_default().to_string()
}

/// Step 5: logs.zip from the run list (by the session cookie) holds every robot's files.
async fn logs_download(page: &Page, run_id: &str, downloads: &Path) -> usize {
    let link = format!("tr[data-run=\"{run_id}\"] a.zip");
    page.wait_for(
        &format!("!!document.querySelector('{}')", link.replace('\'', "\\'")),
        20,
        "the run in the history",
    )
    .await;
    page.click(&link).await;
    // Chromium writes a partial file and renames it when complete: wait until it reads whole.
    let zip_path = downloads.join(format!("{run_id}-logs.zip"));
    let until = Instant::now() + Duration::from_secs(30);
    let names = loop {
        if let Some(n) = zip_names(&zip_path).filter(|n| n.len() >= 2 + 3 * ROBOTS.len()) {
            break n;
        }
        assert!(
            Instant::now() < until,
            "no {} downloaded",
            zip_path.display()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    for robot in ROBOTS {
        let rows = |file: &str| {
            let name = format!("{robot}/{file}");
            let found = names.iter().find(|(n, _)| *n == name);
            assert!(found.is_some(), "{name} in logs.zip: {names:?}");
            found.map_or(0, |x| x.1)
        };
        assert!(rows("odometry.log") > 20, "{robot} odometry rows");
        let (full, control) = (rows("full_log.csv"), rows("control_log.csv"));
        if robot != "smr11" {
            assert!(
                full > 20 && control > 20,
                "{robot} follower rows: {names:?}"
            );
        }
    }
    names.len()
}

/// Step 6: the runs are named by time and order and found by search; one run's analysis, then
/// two side by side with grouped headers.
async fn analysis_compares(page: &Page, run_id: &str, shots: &Path) {
    page.type_into("#runsearch", "smr11 › smr8").await;
    page.wait_for(
        "document.querySelectorAll('#runlist tr[data-run]').length >= 2 && [...document.querySelectorAll('#runlist .runname')].every(n => /\\d\\d:\\d\\d:\\d\\d · smr11 › smr8 › smr15 › smr6/.test(n.textContent))",
        10,
        "the runs by name",
    )
    .await;
    page.click(&format!("button.analyze[data-run=\"{run_id}\"]"))
        .await;
    page.wait_for(
        "document.querySelectorAll('#analysistable tbody tr').length === 3",
        30,
        "the analysis table",
    )
    .await;
    let picks = page
        .eval("[...document.querySelectorAll('#runlist input.pick')].map(i => i.value)")
        .await;
    let picks: Vec<String> = picks
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|v| v.as_str().map(String::from))
        .collect();
    assert!(picks.len() >= 2, "two runs to compare: {picks:?}");
    for id in &picks[..2] {
        page.click(&format!("#runlist input.pick[value=\"{id}\"]"))
            .await;
    }
    page.click("#compare").await;
    page.wait_for(
        "document.querySelectorAll('#analysistable1 tbody tr').length === 3 && document.querySelectorAll('#analysistable2 tbody tr').length === 3 \
         && document.querySelector('#analysistable1 thead th[colspan]').textContent.includes('cross-track')",
        30,
        "two runs side by side with grouped headers",
    )
    .await;
    page.eval("(document.getElementById('analysis').scrollIntoView(), true)")
        .await;
    page.shots(shots, "analysis", "#analysis").await;
}

/// Step 7: the finished run played back on the map: the robots move, the timeline has marks.
async fn replay_moves_the_robots(page: &Page, run_id: &str, shots: &Path) {
    page.type_into("#runsearch", "").await;
    page.click(&format!("button.replay[data-run=\"{run_id}\"]"))
        .await;
    let map = "document.getElementById('map').dataset";
    page.wait_for(
        &format!("{map}.mode === 'replay'"),
        20,
        "the replay to load",
    )
    .await;
    let start = page.eval(&format!("{map}.poses")).await;
    page.eval("(document.getElementById('replayspeed').value = '4', document.getElementById('replayspeed').dispatchEvent(new Event('change')), true)")
        .await;
    page.click("#replayplay").await;
    page.wait_for(
        &format!("Number({map}.replayT) > 2"),
        20,
        "the replay to play",
    )
    .await;
    page.wait_for(
        &format!("{map}.poses !== {start}"),
        20,
        "the robots to move in the replay",
    )
    .await;
    let moved = page
        .eval(&format!(
            "(() => {{ const a = JSON.parse({start}), b = JSON.parse({map}.poses); \
             return Object.keys(a).length === 4 && Object.keys(a).every(k => b[k] && Math.hypot(b[k].x - a[k].x, b[k].y - a[k].y) > 0.05); }})()"
        ))
        .await;
    assert_eq!(moved, json!(true), "every robot moves in the replay");
    let marks = page
        .eval("document.querySelectorAll('#replaymarklist li').length")
        .await;
    assert!(
        marks.as_u64().unwrap_or(0) >= 1,
        "the timeline has marks: {marks}"
    );
    page.click("#replayplay").await;
    page.screenshot(&shots.join("replay.png")).await;
    page.click("#replayexit").await;
    page.wait_for(
        &format!("{map}.mode === 'live'"),
        10,
        "the map to be live again",
    )
    .await;
}

/// Chromium's own network log: every URL it requested (pages, scripts, fetches, the live
/// WebSocket, downloads) and every request line it sent. The token is in no request line,
/// and in no URL but the demo's sign-in link, whose `#token=` fragment stays in the browser
/// (the request line of that navigation is `GET /`). The URLs and request lines counted.
fn no_token_in_any_request(netlog: &Path) -> (usize, usize) {
    let text =
        std::fs::read_to_string(netlog).unwrap_or_else(|e| panic!("{}: {e}", netlog.display()));
    let field = |name: &str| -> Vec<String> {
        text.split(&format!("\"{name}\":\""))
            .skip(1)
            .filter_map(|s| s.split('"').next().map(String::from))
            .collect()
    };
    let link = format!("/#token={TOKEN}");
    let urls: Vec<String> = field("url")
        .into_iter()
        .filter(|u| u.starts_with("http://127.0.0.1") || u.starts_with("ws://127.0.0.1"))
        .collect();
    let lines = field("line");
    for needed in [
        "/api/live/ws",
        "/api/runs",
        "/logs.zip",
        "/app.js",
        "/api/login",
    ] {
        assert!(
            urls.iter().any(|u| u.contains(needed)),
            "the network log has no {needed}: {} URLs",
            urls.len()
        );
    }
    assert!(
        lines.len() > 20,
        "request lines in the network log: {}",
        lines.len()
    );
    for l in &lines {
        assert!(!l.contains(TOKEN), "a request line carries the token: {l}");
    }
    for u in urls.iter().filter(|u| !u.ends_with(&link)) {
        assert!(
            !u.contains(TOKEN) && !u.contains("token="),
            "a URL carries the token: {u}"
        );
    }
    (urls.len(), lines.len())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_drives_a_convoy_in_headless_chromium() {
    let Some(exe) = chromium().filter(|_| Path::new(CHROMEDRIVER).exists()) else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but no Chromium ({CHROMIUM_CANDIDATES:?}) or no {CHROMEDRIVER}; scripts/install-test-deps.sh installs both"
        );
        eprintln!(
            "SKIPPED: dashboard browser test: no Chromium at {CHROMIUM_CANDIDATES:?} or no {CHROMEDRIVER} (run scripts/install-test-deps.sh)"
        );
        return;
    };
    let shots = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/browser-test");
    std::fs::create_dir_all(&shots).unwrap_or_else(|e| panic!("{e}"));
    let dir = common::temp_dir("browser");
    let downloads = dir.join("downloads");
    std::fs::create_dir_all(&downloads).unwrap_or_else(|e| panic!("{e}"));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0);
    let (_demo, url) = start_demo(port, &dir.join("data"));
    assert!(url.ends_with(&format!("/#token={TOKEN}")), "{url}");
    let (_driver, webdriver) = start_chromedriver().await;
    let profile = dir.join("profile");
    let client = open_browser(&exe, &webdriver, &profile, &downloads).await;
    let page = Page { c: client };

    let scale = signed_in_and_live(&page, &url).await;
    a_route_is_drawn(&page).await;
    let run_id = convoy_drives(&page, &scale, &shots).await;
    let acks = parameters_are_pushed(&page, &shots, &downloads).await;
    let sent = estop_latches_until_cleared(&page, &shots).await;
    let files = logs_download(&page, &run_id, &downloads).await;
    analysis_compares(&page, &run_id, &shots).await;
    replay_moves_the_robots(&page, &run_id, &shots).await;
    let hand = the_leader_is_driven_by_hand(&page, port, &shots).await;
    let contacts = common::demo::contacts(&dir);
    assert_eq!(
        contacts,
        0,
        "contacts in the simulated hall: see {}",
        dir.display()
    );
    page.c
        .goto(&url)
        .await
        .unwrap_or_else(|e| panic!("{url}: {e}"));
    the_driven_path_is_saved(&page).await;
    // The demo's link signs in from its fragment, and takes the token out of the address bar.
    page.click("#logout").await;
    page.wait_for("!document.getElementById('login').hidden", 15, "signed out")
        .await;
    // From another page, so the link loads the dashboard afresh (not just a new fragment).
    page.c
        .goto("about:blank")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    page.c
        .goto(&url)
        .await
        .unwrap_or_else(|e| panic!("{url}: {e}"));
    page.wait_for(
        "document.getElementById('whoami').textContent.includes('admin')",
        15,
        "signed in by the link",
    )
    .await;
    let address = page.eval("location.href").await;
    assert!(
        !address.as_str().unwrap_or_default().contains(TOKEN),
        "the token stays in the address bar: {address}"
    );
    let _ = page.c.close().await;
    drop(_driver);
    let (urls, lines) = no_token_in_any_request(&profile.with_extension("netlog.json"));
    eprintln!(
        "browser test: run {run_id}; {acks}; {sent}; logs.zip has {files} files; {hand}; {urls} URLs and {lines} request lines in Chromium's network log, none with the token; screenshots in {}",
        shots.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
