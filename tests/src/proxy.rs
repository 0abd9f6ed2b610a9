//! A TCP proxy that delays what it forwards, both ways, by a random latency per chunk:
//! added latency for fault tests on a kernel without netem. Order is kept (a chunk is
//! released no earlier than the one before it), so TCP above sees a slow, jittery path,
//! never reordering or loss.

use std::net::SocketAddr;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::time::Instant;

/// How much latency to add: uniform in `delay ± jitter`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latency {
    pub delay: Duration,
    pub jitter: Duration,
}

/// Accepts on `listen` and forwards every connection to `upstream` with `latency` added
/// in each direction. Runs until the listener fails.
pub async fn serve(
    listen: SocketAddr,
    upstream: SocketAddr,
    latency: Latency,
    seed: u64,
) -> std::io::Result<()> {
    let listener = TcpListener::bind(listen).await?;
    let mut connection = 0u64;
    loop {
        let (client, from) = listener.accept().await?;
        connection += 1;
        let seed = seed ^ connection.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        tokio::spawn(async move {
            match TcpStream::connect(upstream).await {
                Ok(server) => {
                    tracing::debug!(%from, "proxying");
                    let (cr, cw) = client.into_split();
                    let (sr, sw) = server.into_split();
                    let up = tokio::spawn(pump(cr, sw, latency, seed));
                    let down = tokio::spawn(pump(sr, cw, latency, seed ^ 1));
                    let _ = tokio::join!(up, down);
                }
                Err(e) => tracing::warn!("upstream {upstream} unreachable: {e}"),
            }
        });
    }
}

/// Copies `from` to `to`, each chunk released `latency` after it was read.
async fn pump(
    mut from: tokio::net::tcp::OwnedReadHalf,
    mut to: tokio::net::tcp::OwnedWriteHalf,
    latency: Latency,
    seed: u64,
) {
    let (tx, mut rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let writer = tokio::spawn(async move {
        while let Some((release, bytes)) = rx.recv().await {
            tokio::time::sleep_until(release).await;
            if to.write_all(&bytes).await.is_err() {
                return;
            }
        }
        let _ = to.shutdown().await;
    });
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut last_release = Instant::now();
    let mut buffer = vec![0u8; 64 << 10];
    loop {
        let n = match from.read(&mut buffer).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        let jitter_s = latency.jitter.as_secs_f64();
        let delay_s = latency.delay.as_secs_f64() + rng.random_range(-jitter_s..=jitter_s);
        let release =
            (Instant::now() + Duration::from_secs_f64(delay_s.max(0.0))).max(last_release);
        last_release = release;
        if tx.send((release, buffer[..n].to_vec())).is_err() {
            break;
        }
    }
    drop(tx);
    let _ = writer.await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn bytes_arrive_in_order_and_late() {
        let echo = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let upstream = echo.local_addr().unwrap();
        tokio::spawn(async move {
            let (mut s, _) = echo.accept().await.unwrap();
            let mut buf = vec![0u8; 1 << 16];
            loop {
                let n = s.read(&mut buf).await.unwrap();
                if n == 0 {
                    return;
                }
                s.write_all(&buf[..n]).await.unwrap();
            }
        });
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let listen: SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
        let latency = Latency {
            delay: Duration::from_millis(100),
            jitter: Duration::from_millis(50),
        };
        tokio::spawn(serve(listen, upstream, latency, 7));
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut client = TcpStream::connect(listen).await.unwrap();
        let sent: Vec<u8> = (0..200_000u32).map(|i| (i % 251) as u8).collect();
        let started = Instant::now();
        let (mut r, mut w) = client.split();
        let send = async {
            for chunk in sent.chunks(10_000) {
                w.write_all(chunk).await.unwrap();
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        };
        let mut got = Vec::new();
        let receive = async {
            let mut buf = vec![0u8; 1 << 16];
            while got.len() < sent.len() {
                let n = r.read(&mut buf).await.unwrap();
                got.extend_from_slice(&buf[..n]);
            }
        };
        tokio::join!(send, receive);
        assert_eq!(got, sent, "reordered or lost");
        // Two proxied legs of at least 50 ms each.
        assert!(started.elapsed() >= Duration::from_millis(100));
    }
}
