//! walker-agent
