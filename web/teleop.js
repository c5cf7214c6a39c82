// Driving the leader of a hand-driven run (route "hand"): an operator takes the controls
// (one page at a time, shown to everyone), then drives with the arrow keys or WASD, the
// on-screen pad, or a gamepad. While a key, pad button or stick is held the command goes out
// 15 times a second on the live WebSocket; on release one stop and then nothing. The page
// losing focus, being hidden or closed stops the leader too, and whatever happens to the
// page, the leader's agent stops it 0.3 s after the last command it got.

import { $, esc, setText } from "./util.js";

/** Commands a second while held (the leader's dead-man is 0.3 s). */
const SEND_HZ = 15;
/** What a full key asks for; the leader's agent holds it to the run's hand.* limits. */
const FULL_SPEED_MPS = 0.3;
const FULL_TURN_RAD_S = 1.0;
/** A stick inside this is at rest. */
const STICK_DEADZONE = 0.15;

const KEYS = {
  ArrowUp: "fwd", KeyW: "fwd", ArrowLeft: "left", KeyA: "left", ArrowRight: "right", KeyD: "right",
};

const state = {
  run: null, // the hand-driven run shown
  holders: new Map(), // run -> holder {operator, since_s}
  mine: new Set(), // runs this page holds the controls of
  held: new Set(), // directions held by keys and the pad
  moving: false, // the last command sent was not a stop
  sent: 0,
};

let socket = () => null;

function send(msg) {
  const ws = socket();
  if (ws && ws.readyState === 1) { ws.send(JSON.stringify(msg)); return true; }
  return false;
}

/** The command asked for now: keys and pad, else the first gamepad's left stick. */
function wanted() {
  let fwd = state.held.has("fwd") ? 1 : 0;
  let turn = (state.held.has("left") ? 1 : 0) - (state.held.has("right") ? 1 : 0);
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  if (!fwd && !turn && pads.length) {
    const [x = 0, y = 0] = pads[0].axes;
    fwd = -y > STICK_DEADZONE ? Math.min(1, -y) : 0;
    turn = Math.abs(x) > STICK_DEADZONE ? -x : 0;
  }
  return { v_mps: fwd * FULL_SPEED_MPS, omega_rad_s: turn * FULL_TURN_RAD_S };
}

const driving = () => state.run && state.mine.has(state.run);

/** One tick: the held command sent, or one stop when it was just let go. */
function tick() {
  if (!driving()) return;
  const c = wanted();
  const stop = c.v_mps === 0 && c.omega_rad_s === 0;
  if (stop && !state.moving) return;
  if (send({ type: "teleop", run: state.run, ...c })) state.sent += 1;
  state.moving = !stop;
  render();
}

/** Everything let go, and the leader told to stop at once. */
function letGo() {
  state.held.clear();
  if (driving() && state.moving) send({ type: "teleop", run: state.run, v_mps: 0, omega_rad_s: 0 });
  state.moving = false;
  render();
}

function typing(e) {
  const t = e.target && e.target.tagName;
  return t === "INPUT" || t === "TEXTAREA" || t === "SELECT";
}

function render() {
  const panel = $("drive");
  if (!panel) return;
  panel.hidden = !state.run;
  if (!state.run) return;
  const h = state.holders.get(state.run);
  const who = h ? (state.mine.has(state.run) ? `you (${esc(h.operator)})` : esc(h.operator)) : "nobody";
  $("driver").innerHTML = `driven by <b>${who}</b>`;
  $("drive").dataset.state = state.mine.has(state.run) ? "mine" : h ? "taken" : "free";
  $("takecontrols").hidden = !!h || !state.operator;
  $("releasecontrols").hidden = !state.mine.has(state.run);
  $("drivepad").hidden = !state.mine.has(state.run);
  const c = wanted();
  setText($("driveinfo"), driving()
    ? (state.moving ? `driving: ${c.v_mps.toFixed(2)} m/s, ${c.omega_rad_s.toFixed(2)} rad/s` : "standing: hold ↑ (W) to drive, ← → (A D) to turn")
    : "");
}

/** The run shown changed: its route, and whether this page's user may take controls. */
export function show(run, operator) {
  const hand = run && run.route === "hand" && run.state === "running" ? run.id : null;
  if (hand !== state.run) letGo();
  state.run = hand;
  state.operator = operator;
  render();
}

/** A live message about the controls; true if it was one. */
export function onLive(v, say) {
  if (v.type === "controls") {
    if (v.holder) state.holders.set(v.run, v.holder); else state.holders.delete(v.run);
    if (!v.holder) state.mine.delete(v.run);
    render();
    return true;
  }
  if (v.type === "controls_refused") {
    state.mine.delete(v.run);
    say(v.message, true);
    render();
    return true;
  }
  return false;
}

/** The holders as the server lists them (a page opened mid-run, or reconnected). */
export function setHolders(list) {
  state.holders = new Map(list.map((h) => [h.run, h]));
  // A new connection holds nothing: the server released what the old one held.
  state.mine.clear();
  render();
}

/** Wires the keys, the pad, the buttons and the ticker; `ws()` is the live socket. */
export function wire(ws) {
  socket = ws;
  $("takecontrols").onclick = () => {
    if (!state.run) return;
    // Taken once the server says so (a `controls` message naming this page's user).
    if (send({ type: "take_controls", run: state.run })) state.mine.add(state.run);
    render();
  };
  $("releasecontrols").onclick = () => {
    letGo();
    if (state.run) send({ type: "release_controls", run: state.run });
    state.mine.delete(state.run);
    render();
  };
  window.addEventListener("keydown", (e) => {
    const dir = KEYS[e.code];
    if (!dir || !driving() || typing(e)) return;
    e.preventDefault();
    state.held.add(dir);
    if (!e.repeat) {
      $("drive").dataset.keydown = ((performance.timeOrigin + e.timeStamp) / 1000).toFixed(3);
      tick();
    }
  });
  window.addEventListener("keyup", (e) => {
    const dir = KEYS[e.code];
    if (!dir || !driving()) return;
    e.preventDefault();
    state.held.delete(dir);
    // When the key came up (Unix s, the event's own time): the latency's start.
    $("drive").dataset.keyup = ((performance.timeOrigin + e.timeStamp) / 1000).toFixed(3);
    tick();
  });
  for (const b of document.querySelectorAll("#drivepad button")) {
    const dir = b.dataset.dir;
    b.addEventListener("pointerdown", (e) => { e.preventDefault(); b.setPointerCapture(e.pointerId); state.held.add(dir); tick(); });
    for (const ev of ["pointerup", "pointercancel", "lostpointercapture"]) {
      b.addEventListener(ev, () => { state.held.delete(dir); tick(); });
    }
  }
  window.addEventListener("blur", letGo);
  window.addEventListener("pagehide", letGo);
  document.addEventListener("visibilitychange", () => { if (document.hidden) letGo(); });
  setInterval(tick, 1000 / SEND_HZ);
}

/** A live socket closed: the server let go of whatever it held. */
export function disconnected() {
  state.mine.clear();
  state.held.clear();
  state.moving = false;
  render();
}

/** For tests and the page: commands sent so far, and whether this page drives. */
export function status() {
  return { sent: state.sent, driving: !!driving(), moving: state.moving };
}
