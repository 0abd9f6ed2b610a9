//! Small, frequent, droppable messages (poses): `CongestionControl::Drop`, express,
//! `Priority::Data`. A lost one is replaced by the next.

use crate::LinkError;
use crate::team_session::TeamSession;
use protocol::{WireMessage, decode, encode};
use std::marker::PhantomData;
use tokio::sync::mpsc;
use zenoh::Session;
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

/// Publishes telemetry messages of type `M` on one key, on whichever session the team
/// uses now (a put per message: at a few hertz a declared publisher saves nothing).
pub struct TelemetryPublisher<M> {
    team: TeamSession,
    key: String,
    _message: PhantomData<fn(M)>,
}

impl<M: WireMessage> TelemetryPublisher<M> {
    pub fn new(team: &TeamSession, key: String) -> Self {
        Self {
            team: team.clone(),
            key,
            _message: PhantomData,
        }
    }

    /// Encodes and puts `message`; never blocks on congestion (Zenoh drops instead).
    pub async fn publish(&self, message: &M) -> Result<(), LinkError> {
        let (session, _) = self.team.current();
        session
            .put(&self.key, encode(message)?)
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::Data)
            .express(true)
            .await?;
        Ok(())
    }
}

/// Receives telemetry of type `M`; when the consumer falls `capacity` behind, new
/// messages are dropped (the next one replaces them). Invalid data is logged, dropped.
pub struct TelemetrySubscriber<M> {
    messages: mpsc::Receiver<M>,
    _subscriber: Subscriber<()>,
}

impl<M: WireMessage + Send + 'static> TelemetrySubscriber<M> {
    /// Subscribes to `key` (wildcards allowed, e.g. `tandem/<team>/*/telemetry`).
    pub async fn new(session: &Session, key: String, capacity: usize) -> Result<Self, LinkError> {
        let (tx, messages) = mpsc::channel(capacity.max(1));
        let subscriber = session
            .declare_subscriber(key)
            .callback(
                move |sample: Sample| match decode::<M>(&sample.payload().to_bytes()) {
                    Ok(message) => {
                        // Full: the consumer is behind; dropping is this stream's contract.
                        let _ = tx.try_send(message);
                    }
                    Err(e) => {
                        tracing::warn!(key = %sample.key_expr(), "invalid telemetry dropped: {e}")
                    }
                },
            )
            .await?;
        Ok(Self {
            messages,
            _subscriber: subscriber,
        })
    }

    pub async fn recv(&mut self) -> Option<M> {
        self.messages.recv().await
    }
}
