//! The agent's LiDAR link over TCP (`tcp:HOST:PORT`, as Ethernet URGs speak SCIP 2.2) uses the
//! same codec and handshake: checked against the virtual URG's state machine on a real socket.

use std::time::Duration;

use convoy_agent::lidar::{LidarLink, LidarSource};
use convoy_sim::devices::urg::Urg;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;

#[tokio::test]
async fn tcp_source_handshakes_and_streams() {
    let listener = TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let addr = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
    tokio::spawn(async move {
        let Ok((mut sock, _)) = listener.accept().await else {
            return;
        };
        let mut urg = Urg::new();
        let mut pending = Vec::new();
        let mut buf = [0u8; 256];
        let mut tick = tokio::time::interval(Duration::from_millis(20));
        let scan: Vec<u32> = (0..682).map(|i| 300 + i).collect();
        let mut ts = 0u32;
        loop {
            tokio::select! {
                n = sock.read(&mut buf) => {
                    let Ok(n) = n else { return };
                    if n == 0 { return; }
                    pending.extend_from_slice(&buf[..n]);
                    while let Some(p) = pending.iter().position(|b| *b == b'\n') {
                        let line: Vec<u8> = pending.drain(..=p).collect();
                        let reply = urg.handle_line(String::from_utf8_lossy(&line[..p]).trim(), ts);
                        if sock.write_all(&reply).await.is_err() { return; }
                    }
                }
                _ = tick.tick() => {
                    ts += 100;
                    if let Some(frame) = urg.on_scan(ts, &scan)
                        && sock.write_all(&frame).await.is_err()
                    {
                        return;
                    }
                }
            }
        }
    });
    let source = LidarSource::parse(&format!("tcp:{addr}")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(source, LidarSource::Tcp(addr.to_string()));
    let mut link = LidarLink::open(&source)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(link.geometry().count, 682);
    assert_eq!(
        link.info
            .vv
            .iter()
            .find(|(k, _)| k == "PROT")
            .map(|(_, v)| v.as_str()),
        Some("SCIP 2.0")
    );
    link.start_streaming()
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let scan = link
        .next_scan(Duration::from_secs(2))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scan.ranges_mm.len(), 682);
    assert_eq!(scan.ranges_mm[0], 300);
    let next = link
        .next_scan(Duration::from_secs(2))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(next.timestamp_ms > scan.timestamp_ms);
    assert_eq!(link.dropped_frames, 0);
}
