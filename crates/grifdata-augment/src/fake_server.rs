//! A loopback OpenAI-compatible server for tests and benchmarks: a real HTTP/1.1 server on
//! 127.0.0.1 with scripted faults per instruction. Not for production use.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

/// What the server answers to one request.
#[derive(Debug, Clone)]
pub enum FakeReply {
    /// A numbered list of distinct paraphrases, wrapped in prose.
    Good,
    /// A numbered list of exactly these items.
    Items(Vec<String>),
    /// This message content, verbatim.
    Content(String),
    /// An error status, with an optional `Retry-After` in seconds.
    Status(u16, Option<u64>),
    /// Wait this long, then answer like `Good`.
    Slow(Duration),
    /// HTTP 200 with a body that is not JSON.
    Malformed,
}

#[derive(Default)]
struct State {
    scripts: Vec<(String, VecDeque<FakeReply>)>,
    authorization: Vec<String>,
    prompts: Vec<String>,
}

/// The running server; it stops when dropped.
pub struct FakeServer {
    port: u16,
    latency: Duration,
    requests: Arc<AtomicU64>,
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
}

const FRAMES: [&str; 8] = [
    "please {}",
    "{} now",
    "go and {}",
    "{} carefully",
    "quickly {}",
    "{} right away",
    "kindly {}",
    "{} for me",
];

fn prompt_parts(prompt: &str) -> (usize, String) {
    let n = prompt
        .strip_prefix("Generate ")
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(5);
    let instruction = prompt
        .split("following command: ")
        .nth(1)
        .and_then(|rest| rest.lines().next())
        .unwrap_or(prompt)
        .trim()
        .to_owned();
    (n, instruction)
}

fn good_content(prompt: &str) -> String {
    let (n, instruction) = prompt_parts(prompt);
    let items: Vec<String> = FRAMES
        .iter()
        .take(n)
        .map(|f| f.replace("{}", &instruction))
        .collect();
    numbered(&items)
}

fn numbered(items: &[String]) -> String {
    let list: Vec<String> = items
        .iter()
        .enumerate()
        .map(|(i, t)| format!("{}. {t}.", i + 1))
        .collect();
    format!(
        "Here are some variations:\n\n{}\n\nI hope these help!",
        list.join("\n")
    )
}

fn completion_json(content: &str, prompt: &str) -> String {
    serde_json::json!({
        "id": "chatcmpl-fake",
        "object": "chat.completion",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": prompt.len() / 4, "completion_tokens": content.len() / 4, "total_tokens": (prompt.len() + content.len()) / 4},
    })
    .to_string()
}

fn respond(stream: &mut TcpStream, status: u16, extra_headers: &str, body: &str) {
    let reason = match status {
        200 => "OK",
        429 => "Too Many Requests",
        401 => "Unauthorized",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        _ => "Status",
    };
    let _ = write!(
        stream,
        "HTTP/1.1 {status} {reason}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n{extra_headers}\r\n{body}",
        body.len()
    );
    let _ = stream.flush();
}

fn handle(mut stream: TcpStream, latency: Duration, requests: &AtomicU64, state: &Mutex<State>) {
    let mut reader = BufReader::new(match stream.try_clone() {
        Ok(s) => s,
        Err(_) => return,
    });
    let mut content_length = 0;
    let mut authorization = String::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 {
            return;
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        let lower = line.to_ascii_lowercase();
        if let Some(v) = lower.strip_prefix("content-length:") {
            content_length = v.trim().parse().unwrap_or(0);
        }
        if lower.starts_with("authorization:") {
            line["authorization:".len()..]
                .trim()
                .clone_into(&mut authorization);
        }
    }
    let mut body = vec![0; content_length];
    if reader.read_exact(&mut body).is_err() {
        return;
    }
    requests.fetch_add(1, Ordering::SeqCst);
    let request: serde_json::Value = serde_json::from_slice(&body).unwrap_or_default();
    let prompt = request["messages"][0]["content"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    let reply = {
        let Ok(mut state) = state.lock() else { return };
        state.authorization.push(authorization);
        state.prompts.push(prompt.clone());
        let (_, instruction) = prompt_parts(&prompt);
        state
            .scripts
            .iter_mut()
            .find(|(needle, replies)| instruction.contains(needle.as_str()) && !replies.is_empty())
            .and_then(|(_, replies)| replies.pop_front())
            .unwrap_or(FakeReply::Good)
    };
    thread::sleep(latency);
    match reply {
        FakeReply::Good => respond(
            &mut stream,
            200,
            "",
            &completion_json(&good_content(&prompt), &prompt),
        ),
        FakeReply::Items(items) => respond(
            &mut stream,
            200,
            "",
            &completion_json(&numbered(&items), &prompt),
        ),
        FakeReply::Content(content) => {
            respond(&mut stream, 200, "", &completion_json(&content, &prompt));
        }
        FakeReply::Status(code, retry_after) => {
            let header = retry_after
                .map(|s| format!("Retry-After: {s}\r\n"))
                .unwrap_or_default();
            respond(
                &mut stream,
                code,
                &header,
                r#"{"error": {"message": "scripted failure"}}"#,
            );
        }
        FakeReply::Slow(delay) => {
            thread::sleep(delay);
            respond(
                &mut stream,
                200,
                "",
                &completion_json(&good_content(&prompt), &prompt),
            );
        }
        FakeReply::Malformed => respond(&mut stream, 200, "", "{\"choices\": [ this is not json"),
    }
}

impl FakeServer {
    /// Starts a server answering every request after `latency`.
    ///
    /// # Panics
    /// If no loopback port can be bound.
    #[must_use]
    pub fn start(latency: Duration) -> Self {
        #[allow(
            clippy::expect_used,
            reason = "a test stand-in that cannot bind has nothing to fall back to"
        )]
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
        #[allow(clippy::expect_used, reason = "as above")]
        let port = listener.local_addr().expect("local address").port();
        let server = Self {
            port,
            latency,
            requests: Arc::default(),
            state: Arc::default(),
            stop: Arc::default(),
        };
        let (requests, state, stop) = (
            server.requests.clone(),
            server.state.clone(),
            server.stop.clone(),
        );
        thread::spawn(move || {
            for stream in listener.incoming() {
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                let (requests, state) = (requests.clone(), state.clone());
                thread::spawn(move || handle(stream, latency, &requests, &state));
            }
        });
        server
    }

    /// `http://127.0.0.1:PORT/v1`.
    #[must_use]
    pub fn base_url(&self) -> String {
        format!("http://127.0.0.1:{}/v1", self.port)
    }

    /// Queues replies for requests whose instruction contains `needle`; once they are used
    /// up, such requests get [`FakeReply::Good`].
    pub fn script(&self, needle: &str, replies: Vec<FakeReply>) {
        if let Ok(mut state) = self.state.lock() {
            state.scripts.push((needle.to_owned(), replies.into()));
        }
    }

    /// Requests received so far.
    #[must_use]
    pub fn requests(&self) -> u64 {
        self.requests.load(Ordering::SeqCst)
    }

    /// The Authorization header of every request, in arrival order.
    #[must_use]
    pub fn authorization_headers(&self) -> Vec<String> {
        self.state
            .lock()
            .map(|s| s.authorization.clone())
            .unwrap_or_default()
    }

    /// Prompts received per instruction, for assertions.
    #[must_use]
    pub fn prompts_by_instruction(&self) -> HashMap<String, Vec<String>> {
        let mut out: HashMap<String, Vec<String>> = HashMap::new();
        if let Ok(state) = self.state.lock() {
            for prompt in &state.prompts {
                out.entry(prompt_parts(prompt).1)
                    .or_default()
                    .push(prompt.clone());
            }
        }
        out
    }

    /// The latency every reply waits.
    #[must_use]
    pub fn latency(&self) -> Duration {
        self.latency
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Wake the accept loop so that it sees the flag.
        let _ = TcpStream::connect(("127.0.0.1", self.port));
    }
}
