//! drone-agent
