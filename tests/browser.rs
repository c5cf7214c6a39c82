//! The dashboard in a real headless Chromium against `convoy demo`, driven through WebDriver
//! (fantoccini and Debian's chromedriver) with real clicks and keys: start a convoy, see four
//! robots move, push a parameter and see every acknowledgement, E-STOP, download logs.zip.
//! Screenshots go to `target/browser-test/`. Skips (and says so) only when no Chromium exists
//! and CI is unset.

mod common;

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
            "2",
            "--data",
        ])
        .arg(data)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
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
                "--window-size=1400,1800",
                format!("--user-data-dir={}", profile.display()),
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
        let arg = serde_json::to_value(&e).unwrap_or_default();
        self.c
            .execute("arguments[0].select();", vec![arg])
            .await
            .unwrap_or_else(|e| panic!("select {selector}: {e}"));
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

const CARDS: &str = "[...document.querySelectorAll('#cards .card')]";
const ROBOTS: [&str; 4] = ["smr11", "smr8", "smr15", "smr6"];

/// Step 1: The dashboard with the token: four robots online and live, the thesis order offered.
async fn dashboard_is_live(page: &Page) {
    page.wait_for(
        &format!("{CARDS}.length === 4 && {CARDS}.every(c => c.textContent.includes('link live'))"),
        30,
        "four live robot cards",
    )
    .await;
    page.wait_for(
        "document.getElementById('order').value === 'smr11,smr8,smr15,smr6'",
        10,
        "the thesis order",
    )
    .await;
}

/// Step 2: Start a convoy with the preset the page offers: four robots move on the map, followers
/// use the relayed speed, target points and beams show. The run's id.
async fn convoy_drives(page: &Page, shots: &Path) -> String {
    page.click("#create").await;
    page.wait_for(
        "document.getElementById('message').textContent.includes('running')",
        15,
        "the run to start",
    )
    .await;
    let run_id = page
        .eval("document.getElementById('message').textContent.split(' ')[1]")
        .await
        .as_str()
        .unwrap_or_default()
        .to_string();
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
        &format!("{CARDS}.every(c => Number(c.dataset.speed) > 0.05)"),
        20,
        "all four cards to show speed",
    )
    .await;
    // v2 followers use the speed the server relays from the robot ahead, and say so. On a
    // starved machine a relay can arrive too late and a follower falls back to LiDAR alone for
    // a while (and says that): each card must show the relay in use at some point.
    let relaying = format!(
        "{CARDS}.filter(c => c.textContent.includes('speed of the robot ahead: relayed')).map(c => c.dataset.robot)"
    );
    let mut seen = std::collections::BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(30);
    while seen.len() < 3 {
        if let Some(ids) = page.eval(&relaying).await.as_array() {
            seen.extend(ids.iter().filter_map(|v| v.as_str().map(String::from)));
        }
        assert!(
            Instant::now() < until,
            "follower cards showing the relayed speed in use: {seen:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // Each follower's target point, and the LiDAR beams once asked for.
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
    page.screenshot(&shots.join("live.png")).await;
    page.click("#beams").await;
    run_id
}

/// Step 3: A parameter change, pushed to all, acknowledged by every robot; an invalid value is
/// refused beside its field. The acknowledgements as the page shows them.
async fn parameters_are_pushed(page: &Page, shots: &Path) -> String {
    let field = "#paramform input[name=desired_distance_m]";
    page.wait_for(
        &format!("!!document.querySelector('{field}')"),
        10,
        "the parameter form",
    )
    .await;
    page.type_into(field, "0.55").await;
    page.wait_for(
        "document.querySelector('#diff').textContent.includes('desired_distance_m')",
        5,
        "the diff to show the edit",
    )
    .await;
    page.click("#push").await;
    page.wait_for(
        "document.getElementById('pushresult').textContent.startsWith('pushed as version')",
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
    page.screenshot(&shots.join("params.png")).await;
    page.type_into(field, "-3").await;
    page.click("#push").await;
    page.wait_for(
        "!!document.querySelector('#paramform label[data-field=desired_distance_m] .fielderror')",
        10,
        "the validation message beside the field",
    )
    .await;
    page.click("#revert").await;
    acks.as_str().unwrap_or_default().to_string()
}

/// Step 4: E-STOP by the Escape key, then by the button: every robot stops; then back to the start
/// line. What the page said.
async fn estop_stops_everyone(page: &Page, shots: &Path) -> String {
    let sent = "document.getElementById('message').textContent.startsWith('E-STOP sent to')";
    page.key(Key::Escape).await;
    page.wait_for(sent, 10, "the e-stop to be sent").await;
    let said = page
        .eval("document.getElementById('message').textContent")
        .await;
    page.wait_for(
        &format!("{CARDS}.every(c => Math.abs(Number(c.dataset.speed)) < 0.005)"),
        10,
        "every robot to stop",
    )
    .await;
    // The button does the same as the key.
    page.eval("(document.getElementById('message').textContent = '', true)")
        .await;
    page.click("#estop").await;
    page.wait_for(sent, 10, "the button's e-stop to be sent")
        .await;
    page.screenshot(&shots.join("estopped.png")).await;
    // The demo can carry the robots back to the start line for the next run.
    page.wait_for(
        "!document.getElementById('simreset').hidden",
        5,
        "the start-line button",
    )
    .await;
    page.click("#simreset").await;
    page.wait_for(
        "document.getElementById('message').textContent === 'robots are back on the start line'",
        10,
        "the robots to be back on the start line",
    )
    .await;
    said.as_str().unwrap_or_default().to_string()
}

/// Step 5: logs.zip from the run list holds every robot's files; their number.
async fn logs_download(page: &Page, run_id: &str, downloads: &Path) -> usize {
    page.c
        .refresh()
        .await
        .unwrap_or_else(|e| panic!("reload: {e}"));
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

/// Step 6: The run's analysis tables and the error-by-position plot.
async fn analysis_shows(page: &Page, run_id: &str, shots: &Path) {
    page.click(&format!("button.analyze[data-run=\"{run_id}\"]"))
        .await;
    page.wait_for(
        "document.querySelectorAll('#analysistable tbody tr').length === 3",
        30,
        "the analysis table",
    )
    .await;
    page.eval("(document.getElementById('analysis').scrollIntoView(), true)")
        .await;
    page.screenshot(&shots.join("analysis.png")).await;
}

/// Step 7: the finished run played back on the map: the robots move, the timeline has marks.
async fn replay_moves_the_robots(page: &Page, run_id: &str, shots: &Path) {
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
    page.click("#replayspeed").await;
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
    // Every robot of the run is drawn, and somewhere else than at the start.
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
    let (_driver, webdriver) = start_chromedriver().await;
    let client = open_browser(&exe, &webdriver, &dir.join("profile"), &downloads).await;
    let page = Page { c: client };
    page.c
        .goto(&url)
        .await
        .unwrap_or_else(|e| panic!("{url}: {e}"));

    dashboard_is_live(&page).await;
    let run_id = convoy_drives(&page, &shots).await;
    let acks = parameters_are_pushed(&page, &shots).await;
    let sent = estop_stops_everyone(&page, &shots).await;
    let files = logs_download(&page, &run_id, &downloads).await;
    analysis_shows(&page, &run_id, &shots).await;
    replay_moves_the_robots(&page, &run_id, &shots).await;
    eprintln!(
        "browser test: run {run_id}; {acks}; {sent}; logs.zip has {files} files; screenshots in {}",
        shots.display()
    );
    let _ = page.c.close().await;
    let _ = std::fs::remove_dir_all(&dir);
}
