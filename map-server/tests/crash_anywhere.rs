//! Nothing lost, nothing doubled, whichever step a crash hits: a robot's outbox (the
//! real `link::Outbox` on a file) and the map-server's database (the real `BatchStore`)
//! driven through the delivery protocol one step at a time — commit to the outbox, put
//! on the wire, receive, commit to the database, acknowledge, receive the ack, remove
//! from the outbox — with the robot or the server killed at every single step in turn
//! (its memory and everything on the wire lost, its file kept) and restarted. After the
//! run drains, the database holds exactly the sequence numbers the outbox ever gave,
//! each once, and the outbox holds nothing.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use link::Outbox;
use link::outbox::Unacked;
use map_server::store::{BatchStore, Input};
use protocol::{RobotId, Seq, StreamKind};

const STREAM: StreamKind = StreamKind::TerrainPatch;
const MESSAGES: u64 = 4;

/// Which side a crash hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Robot,
    Server,
}

struct World {
    dir: tempfile::TempDir,
    outbox: Outbox,
    store: BatchStore,
    /// Robot → server, in flight.
    wire: VecDeque<Unacked>,
    /// Server → robot acknowledgements, in flight.
    acks: VecDeque<Seq>,
    /// Received by the server, not yet committed (its memory).
    received: Vec<Unacked>,
    /// Committed, acknowledgement not yet sent (its memory).
    to_ack: Vec<Seq>,
    /// Acknowledged, not yet removed from the outbox (the robot's memory).
    acked: Vec<Seq>,
    produced: u64,
    steps: usize,
    crash: Option<(usize, Side)>,
    crashed: bool,
}

impl World {
    fn new(crash: Option<(usize, Side)>) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let outbox = Outbox::open(&outbox_path(dir.path())).expect("outbox");
        outbox.sequence(STREAM, Seq(1000)).expect("sequence");
        let store = BatchStore::open(&store_path(dir.path())).expect("store");
        Self {
            dir,
            outbox,
            store,
            wire: VecDeque::new(),
            acks: VecDeque::new(),
            received: Vec::new(),
            to_ack: Vec::new(),
            acked: Vec::new(),
            produced: 0,
            steps: 0,
            crash,
            crashed: false,
        }
    }

    /// Counts a step; kills the chosen side when its turn comes. True when this step
    /// was the crash (the step's own effect is lost with it).
    fn step(&mut self) -> bool {
        self.steps += 1;
        let Some((at, side)) = self.crash else {
            return false;
        };
        if self.crashed || self.steps != at {
            return false;
        }
        self.crashed = true;
        self.wire.clear();
        self.acks.clear();
        match side {
            Side::Robot => {
                self.acked.clear();
                // The killed process let go of its file; a new one opens it.
                self.outbox = Outbox::in_memory().expect("placeholder");
                self.outbox = Outbox::open(&outbox_path(self.dir.path())).expect("reopened");
            }
            Side::Server => {
                self.received.clear();
                self.to_ack.clear();
                self.store = BatchStore::in_memory();
                self.store = BatchStore::open(&store_path(self.dir.path())).expect("reopened");
            }
        }
        true
    }

    fn robot_id() -> RobotId {
        RobotId::new("walker1").expect("robot id")
    }

    /// The robot makes its next message: numbered from the outbox, committed, sent.
    fn produce(&mut self) {
        let next = self.outbox.sequence(STREAM, Seq(0)).expect("sequence").next;
        let message = Unacked {
            seq: next,
            bytes: vec![next.0 as u8; 8],
        };
        if self.step() {
            return;
        }
        self.outbox
            .append(STREAM, std::slice::from_ref(&message))
            .expect("append");
        self.produced += 1;
        if self.step() {
            return;
        }
        self.wire.push_back(message);
    }

    /// The robot resends everything its outbox holds (a timeout, or a restart).
    fn resend(&mut self) {
        for message in self.outbox.unacked(STREAM).expect("unacked") {
            if self.step() {
                return;
            }
            self.wire.push_back(message);
        }
    }

    fn server_turn(&mut self) {
        if let Some(message) = self.wire.pop_front() {
            if self.step() {
                return;
            }
            self.received.push(message);
        }
        if !self.received.is_empty() {
            let inputs: Vec<Input> = self
                .received
                .iter()
                .map(|m| Input {
                    stream: STREAM,
                    robot: Self::robot_id(),
                    seq: m.seq,
                    bytes: m.bytes.clone(),
                })
                .collect();
            if self.step() {
                return;
            }
            // Repeats are acknowledged too: their first ack was lost.
            self.store.accept_inputs(&inputs).expect("commit");
            self.to_ack
                .extend(std::mem::take(&mut self.received).iter().map(|m| m.seq));
        }
        for seq in std::mem::take(&mut self.to_ack) {
            if self.step() {
                return;
            }
            self.acks.push_back(seq);
        }
    }

    fn robot_turn(&mut self) {
        while let Some(seq) = self.acks.pop_front() {
            if self.step() {
                return;
            }
            self.acked.push(seq);
        }
        if !self.acked.is_empty() {
            if self.step() {
                return;
            }
            self.outbox
                .remove(STREAM, &std::mem::take(&mut self.acked))
                .expect("remove");
        }
    }

    fn run(&mut self) {
        for _ in 0..MESSAGES {
            self.produce();
            self.server_turn();
            self.robot_turn();
        }
        // Drain: resend what is unacknowledged until nothing is.
        for _ in 0..20 {
            if self.outbox.unacked(STREAM).expect("unacked").is_empty() {
                return;
            }
            self.resend();
            for _ in 0..MESSAGES * 2 {
                self.server_turn();
                self.robot_turn();
            }
        }
        panic!("never drained (crash {:?})", self.crash);
    }

    /// The invariant: the database holds exactly the seqs the outbox gave, once.
    fn check(&self) {
        let sequence = self.outbox.sequence(STREAM, Seq(0)).expect("sequence");
        let given: Vec<Seq> = (sequence.first.0..sequence.next.0).map(Seq).collect();
        let accepted = self
            .store
            .accepted_seqs(STREAM, &Self::robot_id())
            .expect("accepted");
        assert_eq!(accepted, given, "crash {:?}", self.crash);
        assert_eq!(
            self.store.inputs().expect("inputs").len(),
            given.len(),
            "an input stored twice (crash {:?})",
            self.crash
        );
        assert!(self.outbox.unacked(STREAM).expect("unacked").is_empty());
    }
}

fn outbox_path(dir: &Path) -> PathBuf {
    dir.join("robot.outbox.redb")
}

fn store_path(dir: &Path) -> PathBuf {
    dir.join("map.redb")
}

#[test]
fn a_crash_at_any_step_of_either_side_loses_and_doubles_nothing() {
    let mut clean = World::new(None);
    clean.run();
    clean.check();
    assert_eq!(clean.produced, MESSAGES);
    let steps = clean.steps;
    assert!(steps > 20, "{steps} steps");
    for side in [Side::Robot, Side::Server] {
        for at in 1..=steps {
            let mut world = World::new(Some((at, side)));
            world.run();
            assert!(world.crashed, "step {at} never came");
            world.check();
        }
    }
}
