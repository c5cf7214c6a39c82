//! The dashboard in a real headless Chromium against `convoy demo`, driven over the Chrome
//! DevTools Protocol with real mouse and keyboard input: start a convoy, see four robots move,
//! push a parameter and see every acknowledgement, E-STOP, download logs.zip. Screenshots go
//! to `target/browser-test/`. Skips (and says so) only when no Chromium exists and CI is unset.

mod common;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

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

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A minimal DevTools client: one page target, flattened session.
struct Cdp {
    ws: Ws,
    next_id: u64,
    session: Option<String>,
    events: Vec<Value>,
}

impl Cdp {
    async fn call(&mut self, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = &self.session {
            msg["sessionId"] = json!(s);
        }
        self.ws
            .send(Message::Text(msg.to_string().into()))
            .await
            .unwrap_or_else(|e| panic!("devtools send {method}: {e}"));
        let until = Instant::now() + Duration::from_secs(30);
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let next = tokio::time::timeout(left, self.ws.next())
                .await
                .unwrap_or_else(|_| panic!("devtools: no answer to {method}"));
            let Some(Ok(Message::Text(text))) = next else {
                continue;
            };
            let v: Value = serde_json::from_str(&text).unwrap_or_default();
            if v["id"] == id {
                assert!(v.get("error").is_none(), "{method}: {}", v["error"]);
                return v["result"].clone();
            }
            self.events.push(v);
        }
    }

    /// Evaluates a JS expression in the page and returns its JSON value.
    async fn eval(&mut self, expr: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
            )
            .await;
        assert!(
            r.get("exceptionDetails").is_none(),
            "{expr}: {}",
            r["exceptionDetails"]
        );
        r["result"]["value"].clone()
    }

    /// Waits until `expr` is true; panics with `what` after `secs`.
    async fn wait_for(&mut self, expr: &str, secs: u64, what: &str) {
        let until = Instant::now() + Duration::from_secs(secs);
        while self.eval(expr).await != json!(true) {
            assert!(
                Instant::now() < until,
                "timed out waiting for {what} ({expr})"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// A real mouse click at the middle of the element (scrolled into view first).
    async fn click(&mut self, selector: &str) {
        let sel = serde_json::to_string(selector).unwrap_or_default();
        let r = self
            .eval(&format!(
                "(() => {{ const e = document.querySelector({sel}); if (!e) return null; e.scrollIntoView({{block: 'center'}}); const b = e.getBoundingClientRect(); return [b.x + b.width / 2, b.y + b.height / 2]; }})()"
            ))
            .await;
        let (Some(x), Some(y)) = (r[0].as_f64(), r[1].as_f64()) else {
            panic!("nothing to click at {selector}");
        };
        for kind in ["mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1}),
            )
            .await;
        }
    }

    /// Replaces an input's text by typing.
    async fn type_into(&mut self, selector: &str, text: &str) {
        let sel = serde_json::to_string(selector).unwrap_or_default();
        self.click(selector).await;
        self.eval(&format!("document.querySelector({sel}).select(), true"))
            .await;
        self.call("Input.insertText", json!({"text": text})).await;
    }

    async fn key(&mut self, key: &str, code: u32) {
        for kind in ["keyDown", "keyUp"] {
            self.call(
                "Input.dispatchKeyEvent",
                json!({"type": kind, "key": key, "code": key, "windowsVirtualKeyCode": code}),
            )
            .await;
        }
    }

    async fn screenshot(&mut self, path: &Path) {
        let r = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await;
        let png = base64_decode(r["data"].as_str().unwrap_or_default());
        assert!(png.starts_with(b"\x89PNG"), "screenshot is a PNG");
        std::fs::write(path, png).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let (mut out, mut acc, mut bits) = (Vec::with_capacity(s.len() * 3 / 4), 0u32, 0u32);
    for v in s.bytes().filter_map(val) {
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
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

fn start_chromium(exe: &Path, profile: &Path) -> (Reaper, String) {
    let mut child = Command::new(exe)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--window-size=1400,1800",
            "--remote-debugging-port=0",
            "about:blank",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", exe.display()));
    let mut stderr = child.stderr.take().unwrap_or_else(|| panic!("no stderr"));
    let reaper = Reaper(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut reader = BufReader::new(&mut stderr);
        let mut line = String::new();
        while reader.read_line(&mut line).unwrap_or(0) > 0 {
            if let Some(url) = line.trim().strip_prefix("DevTools listening on ") {
                let _ = tx.send(url.to_string());
            }
            line.clear();
        }
        // Keep draining so Chromium never blocks on a full pipe.
        let _ = stderr.read_to_end(&mut Vec::new());
    });
    let url = rx
        .recv_timeout(Duration::from_secs(60))
        .unwrap_or_else(|_| panic!("Chromium did not print its DevTools URL"));
    (reaper, url)
}

fn zip_names(path: &Path) -> Vec<(String, usize)> {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut z = zip::ZipArchive::new(file).unwrap_or_else(|e| panic!("logs.zip: {e}"));
    (0..z.len())
        .map(|i| {
            let mut f = z.by_index(i).unwrap_or_else(|e| panic!("{e}"));
            let mut text = String::new();
            let _ = f.read_to_string(&mut text);
            (
                f.name().map(|n| n.to_string()).unwrap_or_default(),
                text.lines().count(),
            )
        })
        .collect()
}

#[tokio::test(flavor = "current_thread")]
async fn dashboard_drives_a_convoy_in_headless_chromium() {
    let Some(exe) = chromium() else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI is set but no Chromium was found ({CHROMIUM_CANDIDATES:?}); scripts/install-test-deps.sh installs it"
        );
        eprintln!(
            "SKIPPED: dashboard browser test: no Chromium at {CHROMIUM_CANDIDATES:?} (run scripts/install-test-deps.sh)"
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
    let (_browser, devtools) = start_chromium(&exe, &dir.join("profile"));

    let (ws, _) = tokio_tungstenite::connect_async(devtools.as_str())
        .await
        .unwrap_or_else(|e| panic!("devtools: {e}"));
    let mut cdp = Cdp {
        ws,
        next_id: 0,
        session: None,
        events: Vec::new(),
    };
    cdp.call(
        "Browser.setDownloadBehavior",
        json!({"behavior": "allow", "downloadPath": downloads.display().to_string(), "eventsEnabled": true}),
    )
    .await;
    let target = cdp
        .call("Target.createTarget", json!({"url": "about:blank"}))
        .await;
    let attached = cdp
        .call(
            "Target.attachToTarget",
            json!({"targetId": target["targetId"], "flatten": true}),
        )
        .await;
    cdp.session = attached["sessionId"].as_str().map(str::to_string);
    cdp.call("Page.enable", json!({})).await;
    cdp.call(
        "Emulation.setDeviceMetricsOverride",
        json!({"width": 1400, "height": 1800, "deviceScaleFactor": 1, "mobile": false}),
    )
    .await;
    cdp.call("Page.navigate", json!({"url": url})).await;

    // 1. The dashboard with the token: four robots online and live.
    cdp.wait_for(
        "document.querySelectorAll('#cards .card').length === 4 && [...document.querySelectorAll('#cards .card')].every(c => c.textContent.includes('link live'))",
        30,
        "four live robot cards",
    )
    .await;
    cdp.wait_for(
        "document.getElementById('order').value === 'smr11,smr8,smr15,smr6'",
        10,
        "the thesis order",
    )
    .await;

    // 2. Start a convoy with the preset the page offers.
    cdp.click("#create").await;
    cdp.wait_for(
        "document.getElementById('message').textContent.includes('running')",
        15,
        "the run to start",
    )
    .await;
    let run_id = cdp
        .eval("document.getElementById('message').textContent.split(' ')[1]")
        .await
        .as_str()
        .unwrap_or_default()
        .to_string();
    let poses_at = "JSON.parse(document.getElementById('map').dataset.poses || '{}')";
    cdp.wait_for(
        &format!("Object.keys({poses_at}).length === 4"),
        15,
        "four robots on the map",
    )
    .await;
    let start = cdp.eval(poses_at).await;
    cdp.wait_for(
        &format!(
            "(() => {{ const s = {start}, now = {poses_at}; return ['smr11','smr8','smr15','smr6'].every(id => now[id] && Math.hypot(now[id].x - s[id].x, now[id].y - s[id].y) > 0.3); }})()"
        ),
        60,
        "all four robots to move 0.3 m on the map",
    )
    .await;
    cdp.wait_for(
        "[...document.querySelectorAll('#cards .card')].every(c => Number(c.dataset.speed) > 0.05)",
        20,
        "all four cards to show speed",
    )
    .await;
    // v2 followers use the speed the server relays from the robot ahead, and say so.
    cdp.wait_for(
        "[...document.querySelectorAll('#cards .card')].filter(c => c.textContent.includes('speed of the robot ahead: relayed')).length === 3",
        10,
        "three follower cards to show the relayed speed in use",
    )
    .await;
    // Each follower's target point, and the LiDAR beams once asked for.
    cdp.wait_for(
        "Number(document.getElementById('map').dataset.targets) === 3",
        10,
        "three target points",
    )
    .await;
    cdp.click("#beams").await;
    cdp.wait_for(
        "Number(document.getElementById('map').dataset.beams) === 3",
        10,
        "three followers' LiDAR beams",
    )
    .await;
    cdp.screenshot(&shots.join("live.png")).await;
    cdp.click("#beams").await;

    // 3. A parameter change, pushed to all, acknowledged by every robot.
    cdp.wait_for(
        "!!document.querySelector('#paramform input[name=desired_distance_m]')",
        10,
        "the parameter form",
    )
    .await;
    cdp.type_into("#paramform input[name=desired_distance_m]", "0.55")
        .await;
    cdp.wait_for(
        "document.querySelector('#diff').textContent.includes('desired_distance_m')",
        5,
        "the diff to show the edit",
    )
    .await;
    cdp.click("#push").await;
    cdp.wait_for(
        "document.getElementById('pushresult').textContent.startsWith('pushed as version')",
        10,
        "the push to be accepted",
    )
    .await;
    cdp.wait_for(
        "document.querySelectorAll('#acks .ack').length === 4 && [...document.querySelectorAll('#acks .ack')].every(a => a.dataset.acked === 'true')",
        20,
        "every robot to acknowledge",
    )
    .await;
    let acks = cdp
        .eval("document.getElementById('acks').textContent")
        .await;
    cdp.screenshot(&shots.join("params.png")).await;

    // An invalid value is refused with the message beside its field.
    cdp.type_into("#paramform input[name=desired_distance_m]", "-3")
        .await;
    cdp.click("#push").await;
    cdp.wait_for(
        "!!document.querySelector('#paramform label[data-field=desired_distance_m] .fielderror')",
        10,
        "the validation message beside the field",
    )
    .await;
    cdp.click("#revert").await;

    // 4. E-STOP (Escape on the keyboard; the button is the same call): every robot stops.
    cdp.key("Escape", 27).await;
    cdp.wait_for(
        "document.getElementById('message').textContent.startsWith('E-STOP sent to')",
        10,
        "the e-stop to be sent",
    )
    .await;
    let sent = cdp
        .eval("document.getElementById('message').textContent")
        .await;
    cdp.wait_for(
        "[...document.querySelectorAll('#cards .card')].every(c => Math.abs(Number(c.dataset.speed)) < 0.005)",
        10,
        "every robot to stop",
    )
    .await;
    // The button does the same as the key.
    cdp.eval("document.getElementById('message').textContent = '', true")
        .await;
    cdp.click("#estop").await;
    cdp.wait_for(
        "document.getElementById('message').textContent.startsWith('E-STOP sent to')",
        10,
        "the button's e-stop to be sent",
    )
    .await;
    cdp.screenshot(&shots.join("estopped.png")).await;
    // The demo can carry the robots back to the start line for the next run.
    cdp.wait_for(
        "!document.getElementById('simreset').hidden",
        5,
        "the start-line button",
    )
    .await;
    cdp.click("#simreset").await;
    cdp.wait_for(
        "document.getElementById('message').textContent === 'robots are back on the start line'",
        10,
        "the robots to be back on the start line",
    )
    .await;

    // 5. Download logs.zip from the run list and find every robot's files in it.
    cdp.call("Page.reload", json!({})).await;
    cdp.wait_for(
        &format!("!!document.querySelector('tr[data-run=\"{run_id}\"] a.zip')"),
        20,
        "the run in the history",
    )
    .await;
    cdp.click(&format!("tr[data-run=\"{run_id}\"] a.zip")).await;
    let zip_path = downloads.join(format!("{run_id}-logs.zip"));
    let until = Instant::now() + Duration::from_secs(30);
    while !zip_path.exists() {
        assert!(
            Instant::now() < until,
            "no {} downloaded",
            zip_path.display()
        );
        // Chromium writes a partial file and renames it when complete.
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let names = zip_names(&zip_path);
    for robot in ["smr11", "smr8", "smr15", "smr6"] {
        for file in ["full_log.csv", "control_log.csv", "odometry.log"] {
            assert!(
                names.iter().any(|(n, _)| *n == format!("{robot}/{file}")),
                "{robot}/{file} in logs.zip: {names:?}"
            );
        }
        let rows = |file: &str| {
            names
                .iter()
                .find(|(n, _)| *n == format!("{robot}/{file}"))
                .map_or(0, |x| x.1)
        };
        assert!(rows("odometry.log") > 20, "{robot} odometry rows");
        if robot != "smr11" {
            assert!(
                rows("full_log.csv") > 20 && rows("control_log.csv") > 20,
                "{robot} follower rows: {names:?}"
            );
        }
    }

    // 6. The run's analysis tables and the error-by-position plot.
    cdp.click(&format!("button.analyze[data-run=\"{run_id}\"]"))
        .await;
    cdp.wait_for(
        "document.querySelectorAll('#analysistable tbody tr').length === 3",
        30,
        "the analysis table",
    )
    .await;
    cdp.eval("document.getElementById('analysis').scrollIntoView(), true")
        .await;
    cdp.screenshot(&shots.join("analysis.png")).await;
    eprintln!(
        "browser test: run {run_id}; {}; {sent}; logs.zip has {} files; screenshots in {}",
        acks.as_str().unwrap_or_default(),
        names.len(),
        shots.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
