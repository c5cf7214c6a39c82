//! A server's state served on a loopback port, for the tests of both the server and the workspace.

/// Serves `state` on a loopback port until the test ends; its address.
pub async fn serve(state: &convoy_server::Shared) -> std::net::SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let addr = listener.local_addr().unwrap_or_else(|e| panic!("{e}"));
    tokio::spawn(convoy_server::serve(
        listener,
        state.clone(),
        std::future::pending(),
    ));
    addr
}
