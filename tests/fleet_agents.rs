//! Three `auditrl agent` processes share their samples over Zenoh on
//! loopback; one is killed with SIGKILL and seen to leave; restarted under
//! the same id, it recovers the fleet's whole set. Two agents of a fleet
//! closed by TLS (`auditrl fleet-certs`) share theirs.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A port to listen on (below the ephemeral range: see comms' free_port).
fn free_port() -> u16 {
    auditrl_comms::zenoh_link::free_port().unwrap()
}

fn endpoint(port: u16, tls: Option<&Path>) -> String {
    use auditrl_comms::zenoh_link::{loopback_endpoint, loopback_tls_endpoint};
    match tls {
        Some(_) => loopback_tls_endpoint(port),
        None => loopback_endpoint(port),
    }
}

/// A running agent, the last status line it printed and the last lines of
/// its log (for a failure's message: a flaky join shows why it failed).
struct Agent {
    id: u32,
    child: Mutex<Child>,
    last: Arc<Mutex<Option<Value>>>,
    log: Arc<Mutex<VecDeque<String>>>,
}

/// Lines of an agent's log kept for a failure's message.
const LOG_LINES: usize = 400;

/// The log of an agent in a fleet closed by TLS: each link it accepts or
/// opens, with the certificate's common name (a handful of lines). This
/// test failed 3 times in 5,300 runs before `agent` set
/// `fleet_tls::SERIAL_LINK_IO`: robot 1 aborted in Zenoh's TLS link race
/// 0.3 s after its link opened, so robot 0 never saw it join.
const TLS_LOG: &str = "warn,zenoh_transport=debug,zenoh_link_tls=debug";

impl Agent {
    /// Robot `id` listening on `port`, connecting to `connect`, replaying
    /// `script`, in a fleet closed by the TLS directory `tls`.
    fn spawn(
        id: u32,
        port: u16,
        connect: &[u16],
        script: Option<&Path>,
        tls: Option<&Path>,
    ) -> Agent {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_auditrl"));
        cmd.args([
            "agent", "--fleet", "procs", "--map", "paper-1", "--linger", "120",
        ])
        .args(["--id", &id.to_string(), "--listen", &endpoint(port, tls)])
        .env("AUDITRL_LOG", if tls.is_some() { TLS_LOG } else { "warn" })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
        for &p in connect {
            cmd.args(["--connect", &endpoint(p, tls)]);
        }
        if let Some(s) = script {
            cmd.arg("--script").arg(s);
        }
        if let Some(dir) = tls {
            cmd.arg("--fleet-tls").arg(dir);
        }
        let mut child = cmd.spawn().expect("spawn auditrl agent");
        let stdout = child.stdout.take().unwrap();
        let last = Arc::new(Mutex::new(None));
        let sink = last.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    if v["event"] == "status" {
                        *sink.lock().unwrap() = Some(v);
                    }
                }
            }
        });
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(VecDeque::new()));
        let tail = log.clone();
        std::thread::spawn(move || {
            // Bytes, not `lines()`: a line that is not UTF-8 must not stop
            // the reading (and leave the agent writing into a full pipe).
            let mut reader = BufReader::new(stderr);
            let mut line = Vec::new();
            loop {
                line.clear();
                let end = match reader.read_until(b'\n', &mut line) {
                    Ok(0) => Some("[end of the log]".to_string()),
                    Ok(_) => None,
                    Err(e) => Some(format!("[the log could not be read: {e}]")),
                };
                let mut t = tail.lock().unwrap();
                if t.len() == LOG_LINES {
                    t.pop_front();
                }
                match end {
                    Some(why) => break t.push_back(why),
                    None => t.push_back(String::from_utf8_lossy(&line).trim_end().to_string()),
                }
            }
        });
        Agent {
            id,
            child: Mutex::new(child),
            last,
            log,
        }
    }

    /// Its last status and log lines.
    fn report(&self) -> String {
        let log: Vec<String> = self.log.lock().unwrap().iter().cloned().collect();
        let exit = match self.child.lock().unwrap().try_wait() {
            Ok(Some(status)) => format!("exited: {status}"),
            Ok(None) => "running".to_string(),
            Err(e) => format!("unknown: {e}"),
        };
        format!(
            "robot {} ({exit}): last status {:?}\nits log:\n{}",
            self.id,
            self.last.lock().unwrap(),
            log.join("\n")
        )
    }

    /// Waits until the last status satisfies `pred`; returns it. Past the
    /// deadline, fails with the reports of this agent and of `others`.
    fn wait_beside(&self, others: &[&Agent], what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(v) = self.last.lock().unwrap().as_ref() {
                if pred(v) {
                    return v.clone();
                }
            }
            if Instant::now() >= deadline {
                let reports: Vec<String> = std::iter::once(self)
                    .chain(others.iter().copied())
                    .map(Agent::report)
                    .collect();
                panic!("{what}:\n{}", reports.join("\n"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn wait(&self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        self.wait_beside(&[], what, pred)
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        let child = self.child.get_mut().unwrap();
        let _ = child.kill();
        let _ = child.wait();
    }
}

fn members(v: &Value) -> Vec<u64> {
    v["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_u64().unwrap())
        .collect()
}

#[test]
fn three_agent_processes_share_survive_a_kill_and_recover() {
    let dir = std::env::temp_dir().join(format!("auditrl-agents-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Each robot replays the free cells of its own row of paper-1.
    let map = auditrl_env::catalog::load_map("paper-1").unwrap();
    let mut total = 0;
    let scripts: Vec<_> = (0..3u16)
        .map(|r| {
            let p = dir.join(format!("robot{r}.csv"));
            let lines: String = (1..=5u16)
                .filter(|&c| !map.is_obstacle(auditrl_env::Cell::new(1 + 2 * r, c)))
                .map(|c| format!("{},{c},0.{c}\n", 1 + 2 * r))
                .collect();
            total += lines.lines().count();
            std::fs::write(&p, lines).unwrap();
            p
        })
        .collect();
    assert!(total >= 10);

    let ports = [free_port(), free_port(), free_port()];
    let a0 = Agent::spawn(0, ports[0], &[], Some(&scripts[0]), None);
    let a1 = Agent::spawn(1, ports[1], &ports[..1], Some(&scripts[1]), None);
    let mut a2 = Agent::spawn(2, ports[2], &ports[..2], Some(&scripts[2]), None);
    let all = |v: &Value| v["samples"] == total && members(v) == [0, 1, 2];
    let digest = a0.wait("robot 0 holds every sample", all)["digest"].clone();
    for a in [&a1, &a2] {
        let v = a.wait("every robot holds every sample", all);
        assert_eq!(v["digest"], digest, "identical sets");
        assert!(v["drops"].as_object().unwrap().is_empty());
    }

    // SIGKILL: no goodbye; the liveliness token vanishes with the process.
    let t0 = Instant::now();
    let child = a2.child.get_mut().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    for a in [&a0, &a1] {
        a.wait("the others see robot 2 leave", |v| members(v) == [0, 1]);
    }
    eprintln!("kill -9 seen by both others after {:?}", t0.elapsed());

    // Restarted under the same id, without a script: it recovers the
    // fleet's whole set, its own old samples included.
    let a2 = Agent::spawn(2, free_port(), &ports[..2], None, None);
    let v = a2.wait("restarted robot recovers the set", all);
    assert_eq!(v["digest"], digest);
    for a in [&a0, &a1] {
        a.wait("the others see it back", |v| members(v) == [0, 1, 2]);
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn two_agents_of_a_fleet_closed_by_tls_share_their_samples() {
    let dir = std::env::temp_dir().join(format!("auditrl-agents-tls-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let certs = dir.join("certs");
    let status = Command::new(env!("CARGO_BIN_EXE_auditrl"))
        .args(["fleet-certs", "--fleet", "procs", "--members", "0,1"])
        .arg("--out")
        .arg(&certs)
        .env("AUDITRL_LOG", "warn")
        .status()
        .unwrap();
    assert!(status.success());
    let script = dir.join("robot1.csv");
    std::fs::write(&script, "1,1,0.5\n1,2,0.25\n").unwrap();
    let ports = [free_port(), free_port()];
    let a0 = Agent::spawn(0, ports[0], &[], None, Some(&certs));
    let a1 = Agent::spawn(1, ports[1], &ports[..1], Some(&script), Some(&certs));
    let both = |v: &Value| v["samples"] == 2 && members(v) == [0, 1];
    let digest = a1.wait_beside(&[&a0], "robot 1 holds its samples", both)["digest"].clone();
    assert_eq!(
        a0.wait_beside(&[&a1], "robot 0 hears them over TLS", both)["digest"],
        digest
    );
    let _ = std::fs::remove_dir_all(dir);
}
