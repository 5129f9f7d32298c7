//! Running `bpc-daqd` as a process in tests: a temp directory per test, the
//! child's stdout read line by line on a thread and received through a channel
//! with deadlines (events, never fixed sleeps), the status lines parsed, and a
//! minimal HTTP/1.1 client over `std::net::TcpStream`.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// The binary under test.
pub const BIN: &str = env!("CARGO_BIN_EXE_bpc-daqd");

/// A fresh directory for one test (removed first if a previous run left it).
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bpc-daqd-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `fixtures/...` of the workspace.
pub fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures")
        .join(rel)
}

/// The shipped virtual configuration with `recording.flush_interval_s` and
/// `recording.dir` replaced, written into `dir/daq.toml`; the requirement
/// curves point at the fixtures on disk.
pub fn virtual_config(dir: &Path, flush_interval_s: f64) -> PathBuf {
    let text = bpc_daqd::config::VIRTUAL_TOML;
    let reqs = fixture("requirements");
    let mut out = String::new();
    for line in text.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let line = match key {
            "flush_interval_s" => format!("flush_interval_s = {flush_interval_s}"),
            "dir" => format!("dir = {:?}", dir.join("recordings").display().to_string()),
            "x" | "y" | "theta_y" | "theta_x" => {
                format!(
                    "{key} = {:?}",
                    reqs.join(format!("imc-{key}.csv")).display().to_string()
                )
            }
            _ => line.to_string(),
        };
        out.push_str(&line);
        out.push('\n');
    }
    let path = dir.join("daq.toml");
    std::fs::write(&path, out).unwrap();
    path
}

/// One status line of the service, parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusLine {
    /// The whole line.
    pub line: String,
    /// Devices reported `up`.
    pub devices_up: usize,
    /// Devices reported at all.
    pub devices: usize,
    /// `recorder N messages`.
    pub messages: u64,
    /// `recorder .. dropped`.
    pub dropped: u64,
    /// `file PATH`, when a file is open.
    pub file: Option<PathBuf>,
}

impl StatusLine {
    /// Parses `t=..s loop .. | nf up N samples .., .. | recorder M messages B bytes D dropped E errors[ file PATH]`.
    pub fn parse(line: &str) -> Option<StatusLine> {
        if !line.starts_with("t=") {
            return None;
        }
        let mut parts = line.split(" | ");
        let _time_loop = parts.next()?;
        let devices = parts.next()?;
        let recorder = parts.next()?.strip_prefix("recorder ")?;
        let device_list: Vec<&str> = devices.split(", ").collect();
        let devices_up = device_list
            .iter()
            .filter(|d| d.split_whitespace().nth(1) == Some("up"))
            .count();
        let (counts, file) = match recorder.split_once(" file ") {
            Some((c, f)) => (c, Some(PathBuf::from(f))),
            None => (recorder, None),
        };
        let words: Vec<&str> = counts.split_whitespace().collect();
        let number_before = |unit: &str| {
            words
                .windows(2)
                .find(|w| w[1] == unit)
                .and_then(|w| w[0].parse::<u64>().ok())
        };
        Some(StatusLine {
            line: line.to_string(),
            devices_up,
            devices: device_list.len(),
            messages: number_before("messages")?,
            dropped: number_before("dropped")?,
            file,
        })
    }
}

/// One running service at a time per test binary: each runs a virtual bench
/// at 10 kHz in real time, and two at once on a small CI machine would starve
/// each other's heartbeats.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A running `bpc-daqd`; killed (SIGKILL) and reaped on drop.
pub struct Daqd {
    _turn: std::sync::MutexGuard<'static, ()>,
    child: Option<Child>,
    lines: Receiver<String>,
    /// Every stdout line received so far.
    pub seen: Vec<String>,
    stderr: PathBuf,
    /// The HTTP address it printed.
    pub addr: Option<SocketAddr>,
}

impl Daqd {
    /// Starts `bpc-daqd ARGS` in `dir` (its working directory), stderr into
    /// `dir/stderr.log`.
    pub fn spawn(dir: &Path, args: &[&str]) -> Daqd {
        let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let stderr = dir.join("stderr.log");
        let mut child = Command::new(BIN)
            .args(args)
            .current_dir(dir)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("start bpc-daqd");
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Daqd {
            _turn: turn,
            child: Some(child),
            lines: rx,
            seen: Vec::new(),
            stderr,
            addr: None,
        }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().unwrap().id()
    }

    /// What it wrote on stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    fn explain(&self, what: &str, within: Duration) -> String {
        let tail: Vec<&String> = self.seen.iter().rev().take(8).rev().collect();
        format!(
            "waited {within:?} for {what}; last stdout lines: {tail:#?}\nstderr:\n{}",
            self.stderr()
        )
    }

    /// The next stdout line for which `pick` gives `Some`, within `within`;
    /// panics saying `what` was missing.
    pub fn wait_for<T>(
        &mut self,
        what: &str,
        within: Duration,
        mut pick: impl FnMut(&str) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if let Some(t) = pick(&line) {
                        return t;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!("{}", self.explain(what, within)),
                Err(RecvTimeoutError::Disconnected) => panic!(
                    "{}",
                    self.explain(
                        &format!("{what} (stdout closed: the service exited)"),
                        within
                    )
                ),
            }
        }
    }

    /// The next status line satisfying `accept`.
    pub fn wait_status(
        &mut self,
        what: &str,
        within: Duration,
        mut accept: impl FnMut(&StatusLine) -> bool,
    ) -> StatusLine {
        self.wait_for(what, within, |l| StatusLine::parse(l).filter(|s| accept(s)))
    }

    /// Waits for the `listening on http://ADDR` line and remembers ADDR.
    pub fn wait_listening(&mut self, within: Duration) -> SocketAddr {
        let addr = self.wait_for("the `listening on http://ADDR` line", within, |l| {
            let rest = l.split_once("listening on http://")?.1;
            rest.split_whitespace().next()?.parse::<SocketAddr>().ok()
        });
        self.addr = Some(addr);
        addr
    }

    /// Reads stdout to its end (the process exited or closed it) within
    /// `within`, then reaps the process: its exit status and the lines read
    /// in this call.
    pub fn wait_exit(&mut self, within: Duration) -> (ExitStatus, Vec<String>) {
        let deadline = Instant::now() + within;
        let mut rest = Vec::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    rest.push(line);
                }
                Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {
                    panic!("{}", self.explain("the service to exit", within))
                }
            }
        }
        let status = self.child.take().unwrap().wait().unwrap();
        (status, rest)
    }

    /// SIGKILL now (`Child::kill`), and reap.
    pub fn kill9(&mut self) -> ExitStatus {
        let mut child = self.child.take().unwrap();
        child.kill().unwrap();
        child.wait().unwrap()
    }

    /// Sends SIGTERM through `kill(1)`.
    pub fn terminate(&self) {
        let ok = Command::new("kill")
            .arg("-TERM")
            .arg(self.pid().to_string())
            .status()
            .expect("run kill -TERM")
            .success();
        assert!(ok, "kill -TERM {} failed", self.pid());
    }
}

impl Drop for Daqd {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// An HTTP response.
#[derive(Debug)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// Header names in lower case, with their values.
    pub headers: Vec<(String, String)>,
    /// The body as text.
    pub body: String,
}

impl Response {
    /// The first value of header `name` (lower case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The body as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.body))
    }
}

/// One HTTP/1.1 request (`Connection: close`), 5 s timeouts.
pub fn http(addr: SocketAddr, method: &str, path: &str) -> Response {
    let timeout = Duration::from_secs(5);
    let mut s = TcpStream::connect_timeout(&addr, timeout)
        .unwrap_or_else(|e| panic!("connect to {addr}: {e}"));
    s.set_read_timeout(Some(timeout)).unwrap();
    s.set_write_timeout(Some(timeout)).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .unwrap_or_else(|e| panic!("{method} {path}: reading the response: {e}"));
    let text = String::from_utf8(raw).expect("a UTF-8 response");
    let (head, body) = text
        .split_once("\r\n\r\n")
        .unwrap_or_else(|| panic!("{method} {path}: no end of headers in {text:?}"));
    let mut head_lines = head.split("\r\n");
    let status_line = head_lines.next().unwrap();
    let status = status_line
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("bad status line {status_line:?}"));
    let headers: Vec<(String, String)> = head_lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let chunked = headers
        .iter()
        .any(|(n, v)| n == "transfer-encoding" && v.contains("chunked"));
    let body = if chunked {
        dechunk(body)
    } else {
        body.to_string()
    };
    Response {
        status,
        headers,
        body,
    }
}

fn dechunk(mut s: &str) -> String {
    let mut out = String::new();
    loop {
        let (size, rest) = s.split_once("\r\n").expect("chunk size line");
        let n = usize::from_str_radix(size.split(';').next().unwrap().trim(), 16)
            .expect("hex chunk size");
        if n == 0 {
            return out;
        }
        out.push_str(&rest[..n]);
        s = &rest[n + 2..];
    }
}
