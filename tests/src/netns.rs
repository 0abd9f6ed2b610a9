//! A small network lab for fault-injection tests: each program of a team runs in its own
//! network namespace, joined by a veth pair to a bridge in a hub namespace, so faults hit
//! real kernel sockets: random loss and partitions with nftables, bandwidth limits with tc
//! tbf (the kernel here has no netem).
//!
//! Names are `tandem-<pid>-<lab>-<role>` (and `…-hub`). Everything a [`NetLab`] creates is
//! removed when it is dropped, even while a failed test unwinds; namespaces left behind by
//! a test process that was killed outright are removed by the next lab that starts.

use std::net::Ipv4Addr;
use std::path::Path;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

/// The device of every role namespace (the veth end facing the hub).
const DEV: &str = "eth0";
/// The nftables table holding a namespace's fault rules.
const FAULT_TABLE: &str = "tandem_fault";
/// First three octets of the lab's /24; node `i` gets `.i+1`.
const SUBNET: [u8; 3] = [10, 77, 0];

static LABS: AtomicU32 = AtomicU32::new(0);

#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    #[error(
        "network namespaces need root (effective uid {0}); run the fault tests as root, as CI does"
    )]
    NotRoot(u32),
    #[error("`{command}` could not start: {source}")]
    Spawn {
        command: String,
        source: std::io::Error,
    },
    #[error("`{command}` failed ({status}): {stderr}")]
    Failed {
        command: String,
        status: String,
        stderr: String,
    },
    #[error("no node named `{0}` in this lab")]
    UnknownNode(String),
    #[error("too many nodes for one /24: {0}")]
    TooManyNodes(usize),
}

/// One namespace of the lab.
#[derive(Debug, Clone)]
pub struct Node {
    pub role: String,
    pub netns: String,
    pub addr: Ipv4Addr,
}

/// Namespaces on one bridge; see the [module docs](self).
#[derive(Debug)]
pub struct NetLab {
    hub: String,
    /// Namespaces created so far (the hub first), removed in reverse on drop.
    created: Vec<String>,
    nodes: Vec<Node>,
    /// What rules removed by [`NetLab::heal`] had dropped, per role.
    healed_drops: std::sync::Mutex<std::collections::BTreeMap<String, Dropped>>,
}

/// Packets and bytes a fault rule or qdisc dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Dropped {
    pub packets: u64,
    pub bytes: u64,
}

impl NetLab {
    /// Creates the hub with its bridge and one namespace per role, addressed
    /// `10.77.0.1`, `10.77.0.2`, … in `roles` order, loopback up.
    ///
    /// Errors: not root, or an `ip` command failed (whatever was created is removed).
    pub fn new(roles: &[&str]) -> Result<Self, NetnsError> {
        require_root()?;
        if roles.len() > 250 {
            return Err(NetnsError::TooManyNodes(roles.len()));
        }
        remove_leftovers();
        let prefix = format!(
            "tandem-{}-{}",
            std::process::id(),
            LABS.fetch_add(1, Ordering::Relaxed)
        );
        let mut lab = NetLab {
            hub: format!("{prefix}-hub"),
            created: Vec::new(),
            nodes: Vec::new(),
            healed_drops: Default::default(),
        };
        lab.add_namespace(&lab.hub.clone())?;
        ip(&["-n", &lab.hub, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &lab.hub, "link", "set", "br0", "up"])?;
        for (i, role) in roles.iter().enumerate() {
            let host = u8::try_from(i + 1).map_err(|_| NetnsError::TooManyNodes(roles.len()))?;
            let node = Node {
                role: (*role).to_owned(),
                netns: format!("{prefix}-{role}"),
                addr: Ipv4Addr::new(SUBNET[0], SUBNET[1], SUBNET[2], host),
            };
            lab.add_node(&node, i)?;
            lab.nodes.push(node);
        }
        Ok(lab)
    }

    fn add_namespace(&mut self, name: &str) -> Result<(), NetnsError> {
        ip(&["netns", "add", name])?;
        self.created.push(name.to_owned());
        Ok(())
    }

    fn add_node(&mut self, node: &Node, index: usize) -> Result<(), NetnsError> {
        self.add_namespace(&node.netns)?;
        let hub_end = format!("v{index}");
        let ns = node.netns.as_str();
        ip(&[
            "-n", &self.hub, "link", "add", &hub_end, "type", "veth", "peer", "name", DEV, "netns",
            ns,
        ])?;
        ip(&["-n", &self.hub, "link", "set", &hub_end, "master", "br0"])?;
        ip(&["-n", &self.hub, "link", "set", &hub_end, "up"])?;
        let cidr = format!("{}/24", node.addr);
        ip(&["-n", ns, "addr", "add", &cidr, "dev", DEV])?;
        ip(&["-n", ns, "link", "set", DEV, "up"])?;
        ip(&["-n", ns, "link", "set", "lo", "up"])?;
        Ok(())
    }

    pub fn node(&self, role: &str) -> Result<&Node, NetnsError> {
        self.nodes
            .iter()
            .find(|n| n.role == role)
            .ok_or_else(|| NetnsError::UnknownNode(role.to_owned()))
    }

    pub fn addr(&self, role: &str) -> Result<Ipv4Addr, NetnsError> {
        Ok(self.node(role)?.addr)
    }

    /// `program` to be run inside `role`'s namespace (`ip netns exec` execs it, so the
    /// child's pid is the program's).
    pub fn command(&self, role: &str, program: &Path) -> Result<Command, NetnsError> {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.node(role)?.netns])
            .arg(program);
        Ok(cmd)
    }

    /// Drops `percent` % of the packets in and out of `role`'s link at random (replacing
    /// any fault rule there).
    pub fn set_loss(&self, role: &str, percent: u8) -> Result<(), NetnsError> {
        let matcher = format!("numgen random mod 100 < {}", percent.min(100));
        self.fault_rules(role, &matcher)
    }

    /// Cuts `role` off: every packet on its link is dropped until [`NetLab::heal`].
    pub fn partition(&self, role: &str) -> Result<(), NetnsError> {
        self.fault_rules(role, "")
    }

    /// Removes `role`'s loss or partition rules (nothing to do when there are none).
    pub fn heal(&self, role: &str) -> Result<(), NetnsError> {
        let dropped = self.current_drops(role)?;
        {
            let mut healed = self
                .healed_drops
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            let total = healed.entry(role.to_owned()).or_default();
            total.packets += dropped.packets;
            total.bytes += dropped.bytes;
        }
        let script = format!("table inet {FAULT_TABLE}\ndelete table inet {FAULT_TABLE}\n");
        nft_script(&self.node(role)?.netns, &script)
    }

    fn fault_rules(&self, role: &str, matcher: &str) -> Result<(), NetnsError> {
        let script = format!(
            "table inet {t}\ndelete table inet {t}\ntable inet {t} {{\n\
             chain input {{\n type filter hook input priority 0; policy accept;\n \
             iifname \"{DEV}\" {matcher} counter drop\n}}\n\
             chain output {{\n type filter hook output priority 0; policy accept;\n \
             oifname \"{DEV}\" {matcher} counter drop\n}}\n}}\n",
            t = FAULT_TABLE
        );
        nft_script(&self.node(role)?.netns, &script)
    }

    /// What `role`'s fault rules have dropped so far, healed ones included.
    pub fn fault_drops(&self, role: &str) -> Result<Dropped, NetnsError> {
        let current = self.current_drops(role)?;
        let healed = self
            .healed_drops
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(role)
            .copied()
            .unwrap_or_default();
        Ok(Dropped {
            packets: current.packets + healed.packets,
            bytes: current.bytes + healed.bytes,
        })
    }

    /// What `role`'s present fault rules have dropped (zero when there are none).
    fn current_drops(&self, role: &str) -> Result<Dropped, NetnsError> {
        let ns = &self.node(role)?.netns;
        let listed = run(Command::new("ip").args(["netns", "exec", ns, "nft", "list", "ruleset"]))?;
        Ok(sum_counters(&String::from_utf8_lossy(&listed.stdout)))
    }

    /// Limits what `role` sends to `rate` (tc syntax, e.g. `1mbit`) with a token bucket.
    pub fn limit_rate(&self, role: &str, rate: &str) -> Result<(), NetnsError> {
        let ns = &self.node(role)?.netns;
        run(Command::new("ip").args([
            "netns", "exec", ns, "tc", "qdisc", "replace", "dev", DEV, "root", "tbf", "rate", rate,
            "burst", "32kbit", "latency", "400ms",
        ]))
        .map(drop)
    }

    /// Removes `role`'s rate limit.
    pub fn clear_rate(&self, role: &str) -> Result<(), NetnsError> {
        let ns = &self.node(role)?.netns;
        run(Command::new("ip").args([
            "netns", "exec", ns, "tc", "qdisc", "del", "dev", DEV, "root",
        ]))
        .map(drop)
    }

    /// `/proc/net/snmp`'s TCP counter `name` (e.g. `RetransSegs`) inside `role`'s
    /// namespace: the kernel's own recoveries under loss.
    pub fn tcp_counter(&self, role: &str, name: &str) -> Result<u64, NetnsError> {
        let ns = &self.node(role)?.netns;
        let out = run(Command::new("ip").args(["netns", "exec", ns, "cat", "/proc/net/snmp"]))?;
        Ok(snmp_value(&String::from_utf8_lossy(&out.stdout), "Tcp:", name).unwrap_or(0))
    }
}

impl Drop for NetLab {
    fn drop(&mut self) {
        for ns in self.created.iter().rev() {
            remove_namespace(ns);
        }
    }
}

/// Kills what still runs in `ns` (programs a test started there) and deletes it; its
/// veth ends go with it.
fn remove_namespace(ns: &str) {
    if let Ok(out) = Command::new("ip").args(["netns", "pids", ns]).output() {
        for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
            let _ = Command::new("kill").args(["-KILL", pid]).output();
        }
    }
    if let Err(e) = run(Command::new("ip").args(["netns", "del", ns])) {
        tracing::warn!("could not remove namespace {ns}: {e}");
    }
}

/// Removes `tandem-<pid>-…` namespaces whose test process no longer exists.
fn remove_leftovers() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some(name) = line.split_whitespace().next() else {
            continue;
        };
        let owner = name
            .strip_prefix("tandem-")
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok());
        if let Some(pid) = owner
            && !Path::new(&format!("/proc/{pid}")).exists()
        {
            remove_namespace(name);
        }
    }
}

fn require_root() -> Result<(), NetnsError> {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let euid = status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|ids| ids.split_whitespace().nth(1))
        .and_then(|id| id.parse::<u32>().ok())
        .unwrap_or(u32::MAX);
    if euid == 0 {
        Ok(())
    } else {
        Err(NetnsError::NotRoot(euid))
    }
}

fn ip(args: &[&str]) -> Result<(), NetnsError> {
    run(Command::new("ip").args(args)).map(drop)
}

fn describe(cmd: &Command) -> String {
    std::iter::once(cmd.get_program())
        .chain(cmd.get_args())
        .map(|a| a.to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join(" ")
}

fn run(cmd: &mut Command) -> Result<Output, NetnsError> {
    let output = cmd.output().map_err(|source| NetnsError::Spawn {
        command: describe(cmd),
        source,
    })?;
    if output.status.success() {
        Ok(output)
    } else {
        Err(NetnsError::Failed {
            command: describe(cmd),
            status: output.status.to_string(),
            stderr: String::from_utf8_lossy(&output.stderr).trim().to_owned(),
        })
    }
}

fn nft_script(ns: &str, script: &str) -> Result<(), NetnsError> {
    use std::io::Write;
    use std::process::Stdio;
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", ns, "nft", "-f", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let command = describe(&cmd);
    let mut child = cmd.spawn().map_err(|source| NetnsError::Spawn {
        command: command.clone(),
        source,
    })?;
    if let Some(mut stdin) = child.stdin.take() {
        stdin
            .write_all(script.as_bytes())
            .map_err(|source| NetnsError::Spawn {
                command: command.clone(),
                source,
            })?;
    }
    let output = child
        .wait_with_output()
        .map_err(|source| NetnsError::Spawn {
            command: command.clone(),
            source,
        })?;
    if output.status.success() {
        Ok(())
    } else {
        Err(NetnsError::Failed {
            command,
            status: output.status.to_string(),
            stderr: String::from_utf8_lossy(&output.stderr).trim().to_owned(),
        })
    }
}

/// Sums every `counter packets N bytes M` of an `nft list` listing.
fn sum_counters(listing: &str) -> Dropped {
    let mut total = Dropped::default();
    for line in listing.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        for pair in words.windows(5) {
            if pair[0] == "counter" && pair[1] == "packets" && pair[3] == "bytes" {
                total.packets += pair[2].parse::<u64>().unwrap_or(0);
                total.bytes += pair[4].parse::<u64>().unwrap_or(0);
            }
        }
    }
    total
}

/// A counter of `/proc/net/snmp`: a header line and a value line share the prefix.
fn snmp_value(snmp: &str, prefix: &str, name: &str) -> Option<u64> {
    let mut lines = snmp.lines().filter(|l| l.starts_with(prefix));
    let header = lines.next()?;
    let values = lines.next()?;
    let column = header.split_whitespace().position(|h| h == name)?;
    values.split_whitespace().nth(column)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_are_summed_over_rules() {
        let listing = "table inet tandem_fault {\n chain input {\n\t\tiifname \"eth0\" numgen random mod 100 < 20 counter packets 12 bytes 3400 drop\n }\n chain output {\n\t\toifname \"eth0\" numgen random mod 100 < 20 counter packets 3 bytes 100 drop\n }\n}\n";
        assert_eq!(
            sum_counters(listing),
            Dropped {
                packets: 15,
                bytes: 3500
            }
        );
    }

    #[test]
    fn snmp_counter_by_name() {
        let snmp = "Ip: Forwarding DefaultTTL\nIp: 1 64\nTcp: RtoAlgorithm RtoMin RetransSegs\nTcp: 1 200 42\n";
        assert_eq!(snmp_value(snmp, "Tcp:", "RetransSegs"), Some(42));
        assert_eq!(snmp_value(snmp, "Tcp:", "Nope"), None);
    }
}
