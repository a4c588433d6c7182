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
    /// What a weak small model writes: a numbered list of wrong paraphrases of the
    /// instruction (a flipped direction, a changed colour, a lost object, markup,
    /// commentary, numbering residue, an identifier, the original itself).
    Weak,
}

/// The weak model's wrong paraphrases of `instruction`, one of each failure kind the
/// instruction allows.
#[must_use]
pub fn weak_items(instruction: &str) -> Vec<String> {
    let words: Vec<&str> = instruction.split(' ').collect();
    let swap = |from: &[(&str, &str)]| -> Option<String> {
        let mut changed = false;
        let out: Vec<&str> = words
            .iter()
            .map(|w| match from.iter().find(|(a, _)| a == w) {
                Some((_, b)) if !changed => {
                    changed = true;
                    *b
                }
                _ => *w,
            })
            .collect();
        changed.then(|| out.join(" "))
    };
    let mut items = Vec::new();
    items.extend(swap(&[
        ("left", "right"),
        ("right", "left"),
        ("open", "close"),
        ("close", "open"),
        ("on", "off"),
        ("off", "on"),
        ("front", "back"),
        ("back", "front"),
    ]));
    items.extend(swap(&[
        ("red", "blue"),
        ("green", "red"),
        ("blue", "green"),
        ("white", "black"),
        ("purple", "blue"),
        ("yellow", "red"),
        ("black", "white"),
    ]));
    // The target lost: the last word cut off.
    if words.len() > 2 {
        items.push(words[..words.len() - 1].join(" "));
    }
    items.push(format!("**{instruction}**: {instruction}"));
    items.push(format!(
        "The command \"{instruction}\" can be rephrased as follows"
    ));
    items.push("1.2. 2.3".to_owned());
    items.push(words.join("_"));
    items.push(instruction.to_owned());
    items.push("The answer is: 1".to_owned());
    // Another action on the same objects ("take the blue cup" for "knock over the blue cup").
    if let Some((verb, rest)) = words.split_first() {
        let other = if *verb == "take" { "push" } else { "take" };
        items.push(format!("{other} {}", rest.join(" ")));
    }
    items
}

#[derive(Default)]
struct State {
    scripts: Vec<(String, VecDeque<FakeReply>)>,
    authorization: Vec<String>,
    prompts: Vec<String>,
    /// Whether `response_format` (constrained decoding) is supported; if not, such
    /// requests get HTTP 400, as from a server without it.
    structured: bool,
    /// Requests that carried a `response_format`.
    structured_requests: u64,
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
    "{} please",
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

#[allow(
    clippy::too_many_lines,
    reason = "one request, read and answered in order"
)]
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
    let wants_schema = !request["response_format"].is_null();
    let (reply, structured) = {
        let Ok(mut state) = state.lock() else { return };
        state.authorization.push(authorization);
        state.prompts.push(prompt.clone());
        if wants_schema {
            state.structured_requests += 1;
            if !state.structured {
                drop(state);
                respond(
                    &mut stream,
                    400,
                    "",
                    r#"{"error": {"message": "response_format is not supported by this server"}}"#,
                );
                return;
            }
        }
        let (_, instruction) = prompt_parts(&prompt);
        let reply = state
            .scripts
            .iter_mut()
            .find(|(needle, replies)| instruction.contains(needle.as_str()) && !replies.is_empty())
            .and_then(|(_, replies)| replies.pop_front())
            .unwrap_or(FakeReply::Good);
        (reply, wants_schema)
    };
    thread::sleep(latency);
    // A list as the request asked for it: JSON under constrained decoding, else numbered.
    let list = |items: &[String]| {
        if structured {
            serde_json::json!({ "paraphrases": items }).to_string()
        } else {
            numbered(items)
        }
    };
    let (n, instruction) = prompt_parts(&prompt);
    let good: Vec<String> = FRAMES
        .iter()
        .take(n)
        .map(|f| f.replace("{}", &instruction))
        .collect();
    match reply {
        FakeReply::Good => respond(
            &mut stream,
            200,
            "",
            &completion_json(&list(&good), &prompt),
        ),
        FakeReply::Weak => respond(
            &mut stream,
            200,
            "",
            &completion_json(&list(&weak_items(&instruction)), &prompt),
        ),
        FakeReply::Items(items) => {
            respond(
                &mut stream,
                200,
                "",
                &completion_json(&list(&items), &prompt),
            );
        }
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
                &completion_json(&list(&good), &prompt),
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
        // Like OpenAI, vLLM and llama.cpp's server: constrained decoding works.
        server.support_structured_output(true);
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

    /// Whether the server accepts `response_format` (constrained decoding, JSON replies; the
    /// default) or answers such requests with HTTP 400, as a server without it does.
    pub fn support_structured_output(&self, supported: bool) {
        if let Ok(mut state) = self.state.lock() {
            state.structured = supported;
        }
    }

    /// Requests that asked for constrained decoding (`response_format`).
    #[must_use]
    pub fn structured_requests(&self) -> u64 {
        self.state.lock().map_or(0, |s| s.structured_requests)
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
