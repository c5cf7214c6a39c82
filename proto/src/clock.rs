//! The one place the wall clock is read as Unix seconds, for the IO edges (uplink, server,
//! benches); pure cores never call it, they are handed their time.

/// Seconds since the Unix epoch (0 if the clock is before it).
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
