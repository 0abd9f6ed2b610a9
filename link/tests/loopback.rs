//! Real Zenoh sessions over TCP loopback: a router (the map-server's hub) and two
//! clients (robots).
#![allow(clippy::unwrap_used)] // helpers outside #[test] fns

use link::*;
use protocol::{
    BatchId, CellWire, Chunk, DepthBatch, GridGeometryWire, MapBatch, NoiseParams,
    PoseWithCovariance, RobotId, Seq, Sequenced, StreamKind, TeamId, encode, split,
};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

struct Team {
    router: TeamSession,
    drone: TeamSession,
    walker: TeamSession,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

async fn team() -> Team {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let open = |config: LinkConfig| async move {
        TeamSession::fixed(open_session(&config).await.unwrap())
    };
    Team {
        router: open(LinkConfig::router(&endpoint)).await,
        drone: open(LinkConfig::client(&endpoint)).await,
        walker: open(LinkConfig::client(&endpoint)).await,
    }
}

/// A publisher on `key` from `session`, once `session` knows a subscriber for it (a
/// client drops puts for keys it knows no subscriber of).
async fn matched_publisher(
    session: &TeamSession,
    key: String,
) -> zenoh::pubsub::Publisher<'static> {
    let publisher = session.current().0.declare_publisher(key).await.unwrap();
    for _ in 0..100 {
        if publisher.matching_status().await.unwrap().matching() {
            return publisher;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("no subscriber matched");
}

fn team_id() -> TeamId {
    TeamId::new("test").unwrap()
}

fn drone_id() -> RobotId {
    RobotId::new("drone1").unwrap()
}

fn drone_keys() -> StreamKeys {
    StreamKeys {
        team: team_id(),
        robot: drone_id(),
        stream: StreamKind::Depth,
    }
}

fn all_depth() -> StreamSelector {
    StreamSelector {
        team: team_id(),
        stream: StreamKind::Depth,
        robot: None,
    }
}

/// A depth batch whose content identifies it: `n` pseudo-random (barely compressible)
/// points seeded by `tag`, whose stamp is `tag`.
fn depth(tag: u32, n: usize) -> DepthBatch {
    let mut state = u64::from(tag).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 100_000) as f32 * 1e-3
    };
    DepthBatch {
        robot: drone_id(),
        seq: Seq(0),
        stamp_secs: f64::from(tag),
        map_from_sensor: PoseWithCovariance::identity_with_diagonal([0.01; 6]),
        noise: NoiseParams {
            along: [0.01, 0.0, 0.001],
            lateral: [0.005, 0.0, 0.0],
        },
        max_height_m: None,
        points_in_sensor: (0..n).map(|_| [next(), next(), next()]).collect(),
        flight_complete: false,
        anchor: None,
    }
}

fn fast_sender() -> SenderOptions {
    let mut options = SenderOptions::default();
    options.core.window.min_rto = Duration::from_millis(200);
    options.core.window.max_rto = Duration::from_millis(800);
    options
}

async fn sender(team: &TeamSession) -> ReliableSender<DepthBatch> {
    ReliableSender::open(
        team,
        drone_keys(),
        Outbox::in_memory().unwrap(),
        fast_sender(),
    )
    .await
    .unwrap()
}

/// The next delivered message, acknowledged as a durable consumer would.
async fn recv_within<M: protocol::WireMessage + Sequenced + Send + 'static>(
    rx: &mut ReliableReceiver<M>,
    timeout: Duration,
) -> Option<Received<M>> {
    let received = tokio::time::timeout(timeout, rx.recv())
        .await
        .ok()
        .flatten()?;
    rx.acknowledge(&received.robot, received.seq);
    Some(received)
}

async fn drained(tx: &ReliableSender<DepthBatch>, limit: Duration) -> bool {
    tx.drain(limit, Duration::from_secs(1)).await.complete
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delivers_200_messages_including_2mb_chunked_ones() {
    let team = team().await;
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let tx = sender(&team.drone).await;

    // Every 25th message is ~2 MB (175 000 points × 12 bytes): 64 chunks.
    let sizes: Vec<usize> = (0..200)
        .map(|i| if i % 25 == 0 { 175_000 } else { 50 + i })
        .collect();
    let receiving = tokio::spawn(async move {
        let mut got = BTreeMap::new();
        while got.len() < 200 {
            let Some(r) = recv_within(&mut rx, Duration::from_secs(8)).await else {
                break;
            };
            assert!(got.insert(r.seq, r.message).is_none(), "delivered twice");
        }
        (got, rx)
    });
    let mut sent = BTreeMap::new();
    for (tag, &n) in sizes.iter().enumerate() {
        let seq = tx.try_send(depth(tag as u32, n)).unwrap();
        sent.insert(seq, (tag as u32, n));
    }
    let (got, rx) = receiving.await.unwrap();
    assert_eq!(got.len(), 200);
    for (seq, (tag, n)) in &sent {
        let mut expected = depth(*tag, *n);
        expected.set_seq(*seq);
        assert_eq!(got.get(seq), Some(&expected));
    }
    assert!(
        drained(&tx, Duration::from_secs(5)).await,
        "unacked: {}",
        tx.unacked_count()
    );
    // Every frame of every message went out once, plus whatever was resent.
    let mut first_send_bytes = 0u64;
    for (seq, message) in &got {
        let payload = encode(message).unwrap();
        if message.points_in_sensor.len() > 100_000 {
            assert!(
                payload.len() > 1_900_000,
                "big messages stay ~2 MB: {}",
                payload.len()
            );
        }
        let frames = split(*seq, &payload, 32 << 10).unwrap();
        first_send_bytes += frames
            .iter()
            .map(|c| encode(c).unwrap().len() as u64)
            .sum::<u64>();
    }
    let stats = tx.stats();
    assert_eq!((stats.messages, stats.acked, stats.given_up), (200, 200, 0));
    assert!(
        stats.bytes >= first_send_bytes,
        "{stats:?} vs {first_send_bytes}"
    );
    if stats.resends == 0 {
        assert_eq!(stats.bytes, first_send_bytes);
    }
    assert_eq!(rx.stats().messages, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn injected_duplicates_are_delivered_once() {
    let team = team().await;
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let tx = sender(&team.drone).await;
    let mut sent = Vec::new();
    for tag in 0..30 {
        let n = if tag == 7 { 40_000 } else { 10 };
        let seq = tx.try_send(depth(tag, n)).unwrap();
        sent.push((seq, depth(tag, n)));
    }
    let mut got = BTreeMap::new();
    while got.len() < 30 {
        let r = recv_within(&mut rx, Duration::from_secs(5))
            .await
            .expect("message");
        assert!(got.insert(r.seq, r.message).is_none());
    }
    assert!(drained(&tx, Duration::from_secs(3)).await);

    // Replay raw frames of already-delivered messages (a chunked one included) from
    // another session, as a duplicating network or a confused sender would.
    let replay = matched_publisher(&team.walker, drone_keys().data_key()).await;
    for (seq, message) in sent.iter().filter(|(s, _)| s.0 % 3 == 0).chain(&sent[7..8]) {
        let mut message = message.clone();
        message.set_seq(*seq);
        for chunk in split(*seq, &encode(&message).unwrap(), 32 << 10).unwrap() {
            replay.put(encode(&chunk).unwrap()).await.unwrap();
        }
    }
    assert!(
        recv_within(&mut rx, Duration::from_millis(800))
            .await
            .is_none(),
        "duplicate delivered"
    );
    assert!(rx.stats().duplicates >= 10, "{:?}", rx.stats());
    assert_eq!(rx.stats().messages, 30);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_receiver_gets_everything_the_sender_kept() {
    let team = team().await;
    let tx = sender(&team.drone).await;
    for tag in 0..20 {
        tx.try_send(depth(tag, if tag == 3 { 100_000 } else { 20 }))
            .unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(tx.unacked_count(), 20);
    assert!(!drained(&tx, Duration::from_millis(100)).await);

    // The receiver (on the other client, routed through the router) joins late.
    let selector = StreamSelector {
        robot: Some(drone_id()),
        ..all_depth()
    };
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.walker, selector, ReceiverOptions::default())
            .await
            .unwrap();
    let mut tags = Vec::new();
    while tags.len() < 20 {
        let r = recv_within(&mut rx, Duration::from_secs(5))
            .await
            .expect("resent message");
        tags.push(r.message.stamp_secs as u32);
    }
    tags.sort_unstable();
    assert_eq!(tags, (0..20).collect::<Vec<_>>());
    assert!(drained(&tx, Duration::from_secs(3)).await);
    // Nothing went on the wire before the receiver was there (a client drops puts for
    // keys nobody subscribes to), so the late receiver cost no flood of resends: a flood
    // resends every one of the 20. On a starved CPU a few timers fire while their acks
    // wait to be read (6–8 seen with both cores busy beside the test).
    assert!(tx.stats().resends < 10, "{:?}", tx.stats());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_data_and_ack_keys_is_survived() {
    link::cli::init_logging();
    let team = team().await;
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let tx = sender(&team.drone).await;
    let keys = drone_keys();
    let garbage: Vec<Vec<u8>> = vec![
        vec![],
        b"hello".to_vec(),
        vec![0xff; 5000],
        // A well-formed chunk claiming a huge message.
        encode(&Chunk {
            stream_seq: Seq(1),
            index: 0,
            count: 2,
            total_len: 40 << 20,
            bytes: vec![1; 10],
        })
        .unwrap(),
        // A complete chunk whose payload is not a depth batch.
        encode(&Chunk {
            stream_seq: Seq(2),
            index: 0,
            count: 1,
            total_len: 3,
            bytes: vec![1, 2, 3],
        })
        .unwrap(),
    ];
    let data = matched_publisher(&team.walker, keys.data_key()).await;
    let acks = matched_publisher(&team.walker, keys.ack_key()).await;
    for g in &garbage {
        data.put(g.clone()).await.unwrap();
        acks.put(g.clone()).await.unwrap();
    }
    // A depth batch claiming another robot on this robot's key.
    let mut spoofed = depth(0, 5);
    spoofed.robot = RobotId::new("intruder").unwrap();
    for chunk in split(Seq(3), &encode(&spoofed).unwrap(), 1 << 15).unwrap() {
        data.put(encode(&chunk).unwrap()).await.unwrap();
    }
    for tag in 0..10 {
        tx.try_send(depth(tag, 100)).unwrap();
    }
    let mut tags = Vec::new();
    while tags.len() < 10 {
        let r = recv_within(&mut rx, Duration::from_secs(5))
            .await
            .expect("message");
        assert_eq!(r.message.robot, drone_id());
        tags.push(r.message.stamp_secs as u32);
    }
    tags.sort_unstable();
    assert_eq!(tags, (0..10).collect::<Vec<_>>());
    assert!(drained(&tx, Duration::from_secs(3)).await);
    // Refused: three undecodable samples, the chunk holding no depth batch, the spoofed
    // message. The chunk claiming 40 MiB waits as a partial until it goes stale. The
    // garbage comes through another session than the real messages, so it may arrive
    // after them: wait for the count, then check it is not more.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while rx.stats().rejected < 5 && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(rx.stats().rejected, 5, "{:?}", rx.stats());
}

fn geometry() -> GridGeometryWire {
    GridGeometryWire {
        resolution_m: 0.04,
        origin_m: [0.0, 0.0],
        cols: 500,
        rows: 500,
    }
}

/// Batch `id` builds on `id - 1`; batch 4 is large enough to need many chunks.
fn batch(id: u64) -> MapBatch {
    let n = if id == 4 { 120_000 } else { 50 };
    let cells = (0..n)
        .map(|i| CellWire {
            index: (i * 2 + id as u32) % 250_000,
            height_m: id as f32,
            variance_m2: 0.01,
        })
        .collect::<Vec<_>>();
    let mut cells = cells;
    protocol::normalize_cells(&mut cells);
    MapBatch {
        batch: BatchId(id),
        base: (id > 1).then(|| BatchId(id - 1)),
        stamp_secs: id as f64,
        geometry: geometry(),
        cells,
        complete: false,
        landmarks: Vec::new(),
        removed_landmarks: Vec::new(),
        corrections: Vec::new(),
    }
}

fn ids(batches: &[MapBatch]) -> Vec<u64> {
    batches.iter().map(|b| b.batch.0).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batches_are_fetched_by_id_and_missed_ones_caught_up() {
    let team = team().await;
    let timeout = Duration::from_secs(3);
    assert!(matches!(
        fetch_batch(&team.walker.current().0, &team_id(), BatchId(1), timeout).await,
        Err(LinkError::NoReply)
    ));

    let store = Arc::new(MemoryBatchStore::default());
    let router = team.router.current().0;
    let walker = team.walker.current().0;
    let _server = serve_batches(&router, &team_id(), store.clone())
        .await
        .unwrap();
    assert_eq!(
        fetch_latest_batch(&walker, &team_id(), timeout)
            .await
            .unwrap(),
        None
    );
    for id in 1..=5 {
        store.insert(batch(id));
    }
    assert_eq!(
        fetch_batch(&walker, &team_id(), BatchId(4), timeout)
            .await
            .unwrap(),
        Some(batch(4))
    );
    assert_eq!(
        fetch_batch(&walker, &team_id(), BatchId(99), timeout)
            .await
            .unwrap(),
        None
    );
    assert_eq!(
        fetch_latest_batch(&walker, &team_id(), timeout)
            .await
            .unwrap(),
        Some(batch(5))
    );

    // A walker that starts late hears batch 6 live and catches up on 1..=5 first.
    let mut events = subscribe_batches(&team.walker, &team_id(), 256)
        .await
        .unwrap();
    let chain_only = FeedOptions {
        fetch_timeout: timeout,
        snapshot_after_missed: u64::MAX,
        ..FeedOptions::default()
    };
    let mut follower = BatchFollower::new(
        team.walker.clone(),
        team_id(),
        Some(BatchId(0)),
        &chain_only,
    );
    let publisher = BatchPublisher::new(&router, &team_id(), BatchPublisherOptions::default())
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    store.insert(batch(6));
    publisher.publish(batch(6));
    let mut applied = Vec::new();
    while follower.applied() != Some(BatchId(6)) {
        let event = tokio::time::timeout(timeout, events.recv())
            .await
            .unwrap()
            .unwrap();
        applied.extend(follower.on_event(event).await.unwrap());
    }
    assert_eq!(applied, (1..=6).map(batch).collect::<Vec<_>>());

    // Partitioned while 7 and 8 were published: the next announcement brings them.
    store.insert(batch(7));
    store.insert(batch(8));
    assert_eq!(
        ids(&follower.on_announce(BatchId(8)).await.unwrap()),
        vec![7, 8]
    );
    assert!(follower.on_announce(BatchId(8)).await.unwrap().is_empty());
    assert!(follower.on_batch(batch(7)).await.unwrap().is_empty());

    // A walker restored at batch 2 catches up 3..=8 from one announcement.
    let mut restored = BatchFollower::new(
        team.walker.clone(),
        team_id(),
        Some(BatchId(2)),
        &chain_only,
    );
    assert_eq!(
        ids(&restored.on_announce(BatchId(8)).await.unwrap()),
        vec![3, 4, 5, 6, 7, 8]
    );

    // A chain with a hole the server cannot fill is an error, and nothing is applied.
    store.insert(MapBatch {
        base: Some(BatchId(20)),
        ..batch(21)
    });
    let mut fresh = BatchFollower::new(
        team.walker.clone(),
        team_id(),
        Some(BatchId(8)),
        &chain_only,
    );
    assert!(matches!(
        fresh.on_announce(BatchId(21)).await,
        Err(LinkError::MissingBatch(BatchId(20)))
    ));
    assert_eq!(fresh.applied(), Some(BatchId(8)));

    // What the failed catch-up fetched is kept: filling the hole costs one fetch.
    let before = fresh.fetched();
    store.insert(MapBatch {
        base: Some(BatchId(8)),
        ..batch(20)
    });
    assert_eq!(
        ids(&fresh.on_announce(BatchId(21)).await.unwrap()),
        vec![20, 21]
    );
    assert_eq!(fresh.fetched() - before, 1);

    // A feed started now, with nothing applied, fetches one snapshot of everything served
    // (the chain 1..=8, 20, 21) instead of the whole history, then follows live batches.
    let mut feed = follow_batches(
        &team.walker,
        &team_id(),
        None,
        FeedOptions {
            fetch_timeout: timeout,
            announce_grace: Duration::from_millis(100),
            queue: 64,
            ..FeedOptions::default()
        },
    )
    .await
    .unwrap();
    let first = tokio::time::timeout(timeout, feed.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!((first.batch, first.base), (BatchId(21), None));
    // Brute force: each cell holds what the last batch of the chain that set it said.
    let chain: Vec<MapBatch> = [1, 2, 3, 4, 5, 6, 7, 8]
        .into_iter()
        .map(batch)
        .chain([
            MapBatch {
                base: Some(BatchId(8)),
                ..batch(20)
            },
            MapBatch {
                base: Some(BatchId(20)),
                ..batch(21)
            },
        ])
        .collect();
    let mut expected = BTreeMap::new();
    for b in &chain {
        for cell in &b.cells {
            expected.insert(cell.index, *cell);
        }
    }
    assert_eq!(first.cells, expected.into_values().collect::<Vec<_>>());
    assert_eq!(feed.fetched(), 1);
    store.insert(MapBatch {
        base: Some(BatchId(21)),
        ..batch(22)
    });
    publisher.publish(MapBatch {
        base: Some(BatchId(21)),
        ..batch(22)
    });
    let next = tokio::time::timeout(timeout, feed.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(next.batch, BatchId(22));
    assert!(feed.server_heard());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_flows_and_sender_rejects_foreign_robots() {
    let team = team().await;
    let key = protocol::keys::robot_stream(&team_id(), &drone_id(), StreamKind::Telemetry);
    let all = protocol::keys::robot_stream_all(&team_id(), StreamKind::Telemetry);
    let mut sub =
        TelemetrySubscriber::<protocol::WalkerTelemetry>::new(&team.router.current().0, all, 16)
            .await
            .unwrap();
    let publisher = TelemetryPublisher::new(&team.drone, key);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let telemetry = protocol::WalkerTelemetry {
        robot: drone_id(),
        stamp_secs: 1.5,
        pose: PoseWithCovariance::identity_with_diagonal([0.1; 6]),
        goal_reached: false,
    };
    publisher.publish(&telemetry).await.unwrap();
    let got = tokio::time::timeout(Duration::from_secs(3), sub.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(got, telemetry);

    let tx = sender(&team.drone).await;
    let mut foreign = depth(0, 1);
    foreign.robot = RobotId::new("drone2").unwrap();
    assert!(matches!(
        tx.try_send(foreign),
        Err(SendError::Link(LinkError::WrongRobot { .. }))
    ));
    assert_eq!(tx.unacked_count(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resends_after_the_router_comes_back() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = open_session(&LinkConfig::router(&endpoint)).await.unwrap();
    let drone = TeamSession::fixed(open_session(&LinkConfig::client(&endpoint)).await.unwrap());
    let tx = sender(&drone).await;
    router.close().await.unwrap();
    for tag in 0..5 {
        tx.try_send(depth(tag, 30_000)).unwrap();
    }
    // The map-server restarts on the same endpoint; the client reconnects by itself.
    let router = TeamSession::fixed(open_session(&LinkConfig::router(&endpoint)).await.unwrap());
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let mut tags = Vec::new();
    while tags.len() < 5 {
        let r = recv_within(&mut rx, Duration::from_secs(8))
            .await
            .expect("message after reconnection");
        tags.push(r.message.stamp_secs as u32);
    }
    tags.sort_unstable();
    assert_eq!(tags, vec![0, 1, 2, 3, 4]);
    assert!(drained(&tx, Duration::from_secs(3)).await);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_is_acknowledged_before_the_receiver_says_it_is_durable() {
    let team = team().await;
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let tx = sender(&team.drone).await;
    for tag in 0..5 {
        tx.try_send(depth(tag, 200)).unwrap();
    }
    let mut delivered = Vec::new();
    while delivered.len() < 5 {
        let r = tokio::time::timeout(Duration::from_secs(5), rx.recv())
            .await
            .unwrap()
            .unwrap();
        delivered.push(r);
    }
    // Delivered but not committed: resends arrive, nothing is delivered twice, nothing
    // is acknowledged.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(tx.unacked_count(), 5);
    assert!(rx.try_recv().is_none(), "a resend was delivered again");
    assert!(tx.stats().resends > 0, "{:?}", tx.stats());
    for r in &delivered[..3] {
        rx.acknowledge(&r.robot, r.seq);
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(tx.unacked_count(), 2);
    for r in &delivered[3..] {
        rx.acknowledge(&r.robot, r.seq);
    }
    assert!(drained(&tx, Duration::from_secs(3)).await);
}

/// Opens the outbox as soon as the dropped sender's task has let go of it.
async fn reopen(path: &std::path::Path) -> Outbox {
    for _ in 0..100 {
        if let Ok(outbox) = Outbox::open(path) {
            return outbox;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("outbox still held");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_sender_resends_its_outbox_and_continues_its_sequence() {
    let team = team().await;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("drone1/outbox.redb");
    let first_run_seqs: Vec<Seq> = {
        let outbox = Outbox::open(&path).unwrap();
        let tx =
            ReliableSender::<DepthBatch>::open(&team.drone, drone_keys(), outbox, fast_sender())
                .await
                .unwrap();
        let seqs = (0..8)
            .map(|tag| tx.try_send(depth(tag, 5_000)).unwrap())
            .collect();
        // Committed to the outbox (nobody listens, so nothing is acknowledged).
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(tx.unacked_count(), 8);
        // Dropped, as a killed process loses it (its task lets go of the file soon after).
        drop(tx);
        seqs
    };
    let outbox = reopen(&path).await;
    let tx = ReliableSender::<DepthBatch>::open(&team.drone, drone_keys(), outbox, fast_sender())
        .await
        .unwrap();
    assert_eq!(tx.unacked_count(), 8, "restored from the outbox");
    let next = tx.try_send(depth(100, 10)).unwrap();
    assert!(next > *first_run_seqs.last().unwrap(), "sequence continues");
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&team.router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let mut got = Vec::new();
    while got.len() < 9 {
        let r = recv_within(&mut rx, Duration::from_secs(5))
            .await
            .expect("message from the outbox");
        got.push(r.seq);
    }
    got.sort_unstable();
    let mut expected = first_run_seqs.clone();
    expected.push(next);
    assert_eq!(got, expected);
    assert!(drained(&tx, Duration::from_secs(3)).await);
    tx.close().await;
    // Acknowledged messages left the outbox for good.
    let outbox = reopen(&path).await;
    assert!(outbox.unacked(StreamKind::Depth).unwrap().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_that_carries_nothing_reopens_the_session() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = open_session(&LinkConfig::router(&endpoint)).await.unwrap();
    let drone = TeamSession::open(&LinkConfig::client(&endpoint), Duration::from_secs(60))
        .await
        .unwrap();
    let (first_session, _) = drone.current();
    // A receiver that is there but never acknowledges, as over a transport that carries
    // nothing back.
    let _black_hole = router
        .declare_subscriber(drone_keys().data_key())
        .callback(|_| {})
        .await
        .unwrap();
    let mut options = fast_sender();
    options.core.stall_after = Duration::from_secs(2);
    let tx = ReliableSender::<DepthBatch>::open(
        &drone,
        drone_keys(),
        Outbox::in_memory().unwrap(),
        options,
    )
    .await
    .unwrap();
    tx.try_send(depth(1, 100)).unwrap();
    let mut waited = Duration::ZERO;
    while drone.reopens() == 0 {
        assert!(
            waited < Duration::from_secs(20),
            "no reopen: {:?}",
            tx.stats()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
        waited += Duration::from_millis(100);
    }
    assert_ne!(drone.current().0.zid(), first_session.zid());
    assert!(tx.stats().stalls >= 1);
    // On the new session the stream delivers to a real receiver.
    let router = TeamSession::fixed(router);
    let mut rx =
        ReliableReceiver::<DepthBatch>::new(&router, all_depth(), ReceiverOptions::default())
            .await
            .unwrap();
    let r = recv_within(&mut rx, Duration::from_secs(10))
        .await
        .expect("delivered after the reopen");
    assert_eq!(r.message.stamp_secs, 1.0);
    assert!(drained(&tx, Duration::from_secs(5)).await);
}
