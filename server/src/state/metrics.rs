//! The metrics registry, rendered as `/metrics` in the Prometheus text format: per robot its link age, scan rate,
//! scan-to-command latency, dropped frames, spool depth and parameter version; the server's
//! request latency by route, live WebSocket clients and e-stops. A registry per server (no
//! global state); robot gauges are read from the hub at each scrape.

use prometheus::{
    Encoder, GaugeVec, HistogramOpts, HistogramVec, IntCounter, IntGauge, Opts, Registry,
    TextEncoder,
};

use crate::state::hub::Hub;

/// Latency buckets in seconds: 1 ms to 10 s.
const LATENCY_BUCKETS_S: &[f64] = &[
    0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0,
];

/// The server's metrics: prometheus handles, so a clone counts into the same registry.
#[derive(Debug, Clone)]
pub struct Metrics {
    registry: Registry,
    link_age_s: GaugeVec,
    scan_rate_hz: GaugeVec,
    dropped_frames: GaugeVec,
    spool_records: GaugeVec,
    param_version: GaugeVec,
    online: GaugeVec,
    scan_to_command_s: HistogramVec,
    pub(crate) request_s: HistogramVec,
    live_clients: IntGauge,
    estops: IntCounter,
    estop_latched: IntGauge,
    records_after_end: IntCounter,
    pub(crate) logins_refused: IntCounter,
    pub(crate) logins_throttled: IntCounter,
    pub(crate) foxglove_clients: IntGauge,
    pub(crate) foxglove_refused: IntCounter,
    pub(crate) foxglove_dropped: IntCounter,
}

fn gauge(registry: &Registry, name: &str, help: &str) -> GaugeVec {
    let g = GaugeVec::new(Opts::new(name, help), &["robot"]).unwrap_or_else(|e| {
        unreachable!("metric {name}: {e}");
    });
    let _ = registry.register(Box::new(g.clone()));
    g
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let registry = Registry::new_custom(Some("convoy".into()), None).unwrap_or_default();
        let histogram = |name: &str, help: &str, labels: &[&str]| {
            let opts = HistogramOpts::new(name, help).buckets(LATENCY_BUCKETS_S.to_vec());
            let h = HistogramVec::new(opts, labels)
                .unwrap_or_else(|e| unreachable!("metric {name}: {e}"));
            let _ = registry.register(Box::new(h.clone()));
            h
        };
        let int_gauge = |name: &str, help: &str| {
            let g = IntGauge::new(name, help).unwrap_or_else(|e| unreachable!("{name}: {e}"));
            let _ = registry.register(Box::new(g.clone()));
            g
        };
        let estops = IntCounter::new(
            "estops_total",
            "E-stops pressed (or robots that stopped themselves) since the server started",
        )
        .unwrap_or_else(|e| unreachable!("estops_total: {e}"));
        let _ = registry.register(Box::new(estops.clone()));
        let counter = |name: &str, help: &str| {
            let c = IntCounter::new(name, help).unwrap_or_else(|e| unreachable!("{name}: {e}"));
            let _ = registry.register(Box::new(c.clone()));
            c
        };
        Self {
            records_after_end: counter(
                "records_after_end_total",
                "Records refused because their run was over when they were made",
            ),
            logins_refused: counter(
                "logins_refused_total",
                "Logins refused: not a person's token",
            ),
            logins_throttled: counter(
                "logins_throttled_total",
                "Logins (and Foxglove operator tokens) not checked: too many failures from the source or for the name",
            ),
            foxglove_clients: int_gauge("foxglove_clients", "Clients on the Foxglove port"),
            foxglove_refused: counter(
                "foxglove_refused_total",
                "Foxglove connections refused: no viewer token, a foreign Origin or Host, or too many clients",
            ),
            foxglove_dropped: counter(
                "foxglove_dropped_total",
                "Foxglove clients dropped for falling behind",
            ),
            link_age_s: gauge(
                &registry,
                "robot_link_age_seconds",
                "Seconds since anything came from the robot's agent",
            ),
            scan_rate_hz: gauge(
                &registry,
                "robot_scan_rate_hz",
                "LiDAR scans per second the robot's agent reports",
            ),
            dropped_frames: gauge(
                &registry,
                "robot_dropped_frames",
                "Scans the agent's LiDAR reader dropped since the agent started",
            ),
            spool_records: gauge(
                &registry,
                "robot_spool_records",
                "Records in the agent's spool not yet acknowledged by the server",
            ),
            param_version: gauge(
                &registry,
                "robot_param_version",
                "The parameter version the robot runs with",
            ),
            online: gauge(
                &registry,
                "robot_online",
                "1 while the robot's agent is connected",
            ),
            scan_to_command_s: histogram(
                "robot_scan_to_command_seconds",
                "From a scan's arrival to its wheel command written, per follower step",
                &["robot"],
            ),
            request_s: histogram(
                "http_request_duration_seconds",
                "HTTP request latency by route, method and status class",
                &["method", "route", "status"],
            ),
            live_clients: int_gauge("live_clients", "Browsers on the live WebSocket"),
            estop_latched: int_gauge(
                "estop_latched",
                "1 while the hall is e-stopped (until an operator clears it)",
            ),
            estops,
            registry,
        }
    }

    /// A robot's telemetry: its step latency goes into the histogram.
    pub fn telemetry(&self, robot: &str, t: &convoy_proto::wire::Telemetry) {
        if let Some(ms) = t.scan_to_command_ms {
            self.scan_to_command_s
                .with_label_values(&[robot])
                .observe(ms / 1000.0);
        }
    }

    /// `n` records refused: made after their run was over.
    pub fn records_after_end(&self, n: u64) {
        self.records_after_end.inc_by(n);
    }

    pub fn estop(&self) {
        self.estops.inc();
    }

    /// The text exposition, with the robot gauges read from the hub now.
    pub fn render(&self, hub: &Hub, estop_latched: bool) -> String {
        for g in [
            &self.link_age_s,
            &self.scan_rate_hz,
            &self.dropped_frames,
            &self.spool_records,
            &self.param_version,
            &self.online,
        ] {
            g.reset();
        }
        for r in hub.snapshot() {
            let l = [r.id.as_str()];
            self.online.with_label_values(&l).set(1.0);
            self.link_age_s.with_label_values(&l).set(r.link_age_s);
            if let Some(t) = r.telemetry {
                self.scan_rate_hz.with_label_values(&l).set(t.scan_hz);
                self.dropped_frames
                    .with_label_values(&l)
                    .set(t.dropped_frames as f64);
                self.spool_records
                    .with_label_values(&l)
                    .set(t.spool_records as f64);
                self.param_version
                    .with_label_values(&l)
                    .set(f64::from(t.param_version));
            }
        }
        self.live_clients.set(hub.live_clients() as i64);
        self.estop_latched.set(i64::from(estop_latched));
        let mut out = Vec::new();
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut out) {
            tracing::error!(error = %e, "metrics not encoded");
        }
        String::from_utf8(out).unwrap_or_default()
    }
}
