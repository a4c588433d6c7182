//! A client for any OpenAI-compatible `/chat/completions` endpoint (OpenAI, vLLM,
//! llama.cpp's server, Ollama), with the retry rules of the augment stage.

use std::fmt;
use std::sync::Once;
use std::time::Duration;

use serde::Deserialize;

use crate::error::{AugmentError, Result};

/// An API key. It prints as `<redacted>` and is sent only in the Authorization header.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl ApiKey {
    /// Wraps a key; empty keys are `None`.
    #[must_use]
    pub fn new(key: &str) -> Option<Self> {
        let key = key.trim();
        (!key.is_empty()).then(|| Self(key.to_owned()))
    }

    /// Removes the key from text that may echo it (server error bodies).
    #[must_use]
    pub fn redact(&self, text: &str) -> String {
        text.replace(&self.0, "<redacted>")
    }
}

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(<redacted>)")
    }
}

/// Connection and sampling settings.
#[derive(Debug, Clone)]
pub struct OpenAiSettings {
    /// Base URL up to `/v1`, e.g. `https://api.openai.com/v1`.
    pub base_url: String,
    /// Model name.
    pub model: String,
    /// Bearer key; local servers usually need none.
    pub api_key: Option<ApiKey>,
    /// Sampling temperature.
    pub temperature: f32,
    /// Completion token limit per request.
    pub max_completion_tokens: u32,
    /// Per-request timeout.
    pub timeout: Duration,
    /// Tries per request (the first included) on 429, 5xx, timeouts and malformed replies.
    pub max_attempts: u32,
    /// First backoff; doubled each retry, with jitter.
    pub backoff_base: Duration,
    /// Longest wait between tries, `Retry-After` included.
    pub backoff_max: Duration,
}

impl OpenAiSettings {
    /// Defaults for `base_url` and `model`.
    #[must_use]
    pub fn new(base_url: &str, model: &str, api_key: Option<ApiKey>) -> Self {
        Self {
            base_url: base_url.trim_end_matches('/').to_owned(),
            model: model.to_owned(),
            api_key,
            temperature: 0.7,
            max_completion_tokens: 256,
            timeout: Duration::from_secs(30),
            max_attempts: 5,
            backoff_base: Duration::from_millis(500),
            backoff_max: Duration::from_secs(30),
        }
    }

    /// `host[:port]` of the base URL, for cache keys.
    #[must_use]
    pub fn host(&self) -> String {
        reqwest::Url::parse(&self.base_url)
            .ok()
            .and_then(|u| {
                u.host_str().map(|h| {
                    u.port()
                        .map_or_else(|| h.to_owned(), |p| format!("{h}:{p}"))
                })
            })
            .unwrap_or_default()
    }
}

/// Token counts reported by the server.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Usage {
    /// Prompt tokens.
    pub prompt_tokens: u64,
    /// Completion tokens.
    pub completion_tokens: u64,
}

impl Usage {
    /// Both counts.
    #[must_use]
    pub fn total(&self) -> u64 {
        self.prompt_tokens + self.completion_tokens
    }
}

/// How one try failed.
#[derive(Debug, Clone, PartialEq)]
pub enum CallError {
    /// Worth trying again (429, 5xx, timeout, connection, malformed reply).
    Retryable {
        /// What happened.
        reason: String,
        /// The server's `Retry-After`, when given.
        retry_after: Option<Duration>,
    },
    /// Trying again cannot help (bad key, bad model, bad request).
    Fatal(String),
    /// The server refused a request with a `response_format` (HTTP 400): it has no
    /// constrained decoding.
    NoStructuredOutput(String),
}

/// The JSON schema of a reply under constrained decoding: exactly `n` strings.
#[must_use]
pub fn paraphrase_schema(n: usize) -> serde_json::Value {
    serde_json::json!({
        "type": "json_schema",
        "json_schema": {
            "name": "paraphrases",
            "strict": true,
            "schema": {
                "type": "object",
                "properties": {
                    "paraphrases": {
                        "type": "array",
                        "items": {"type": "string"},
                        "minItems": n,
                        "maxItems": n
                    }
                },
                "required": ["paraphrases"],
                "additionalProperties": false
            }
        }
    })
}

#[derive(Deserialize)]
struct Reply {
    choices: Vec<Choice>,
    usage: Option<ReplyUsage>,
}

#[derive(Deserialize)]
struct Choice {
    message: Message,
}

#[derive(Deserialize)]
struct Message {
    content: Option<String>,
}

#[derive(Deserialize)]
struct ReplyUsage {
    prompt_tokens: Option<u64>,
    completion_tokens: Option<u64>,
}

/// The HTTP client.
#[derive(Debug, Clone)]
pub struct Client {
    http: reqwest::Client,
    settings: OpenAiSettings,
    url: String,
}

static TLS_PROVIDER: Once = Once::new();

impl Client {
    /// Builds a client; fails on an unusable base URL.
    pub fn new(settings: OpenAiSettings) -> Result<Self> {
        TLS_PROVIDER.call_once(|| {
            #[allow(deprecated, reason = "ring builds with cc alone (aws-lc needs more of a C toolchain); post-quantum key exchange is not needed here")]
            let _ = rustls::crypto::ring::default_provider().install_default();
        });
        let url = format!("{}/chat/completions", settings.base_url);
        let parsed = reqwest::Url::parse(&url).map_err(|e| {
            AugmentError::from(grifdata_format::BadOption::new(
                "base_url",
                format!("{:?}", settings.base_url),
                format!("not a URL ({e}); use e.g. http://127.0.0.1:8080/v1"),
            ))
        })?;
        if !matches!(parsed.scheme(), "http" | "https") {
            return Err(grifdata_format::BadOption::new(
                "base_url",
                format!("{:?}", settings.base_url),
                format!("must be http or https, not {}", parsed.scheme()),
            )
            .into());
        }
        let http = reqwest::Client::builder()
            .timeout(settings.timeout)
            .build()
            .map_err(|e| AugmentError::Config(format!("cannot build the HTTP client: {e}")))?;
        Ok(Self {
            http,
            settings,
            url,
        })
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &OpenAiSettings {
        &self.settings
    }

    fn redact(&self, text: &str) -> String {
        let text = crate::parse::sanitize_for_report(text);
        self.settings
            .api_key
            .as_ref()
            .map_or(text.clone(), |k| k.redact(&text))
    }

    /// One try: the reply text and token usage.
    pub async fn chat_once(
        &self,
        prompt: &str,
        schema_items: Option<usize>,
    ) -> Result<(String, Usage), CallError> {
        let mut body = serde_json::json!({
            "model": self.settings.model,
            "messages": [{"role": "user", "content": prompt}],
            "temperature": self.settings.temperature,
            "max_tokens": self.settings.max_completion_tokens,
        });
        if let Some(n) = schema_items {
            body["response_format"] = paraphrase_schema(n);
        }
        let mut request = self.http.post(&self.url).json(&body);
        if let Some(key) = &self.settings.api_key {
            request = request.bearer_auth(&key.0);
        }
        let response = request.send().await.map_err(|e| CallError::Retryable {
            reason: if e.is_timeout() {
                "timed out".to_owned()
            } else {
                format!("request failed: {}", self.redact(&e.to_string()))
            },
            retry_after: None,
        })?;
        let status = response.status();
        let retry_after = response
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.trim().parse::<f64>().ok())
            .map(|s| Duration::from_secs_f64(s.clamp(0.0, 3600.0)));
        let text = response.text().await.map_err(|e| CallError::Retryable {
            reason: if e.is_timeout() {
                "timed out reading the reply".to_owned()
            } else {
                "reply cut off".to_owned()
            },
            retry_after: None,
        })?;
        if status.as_u16() == 429 || status.is_server_error() {
            return Err(CallError::Retryable {
                reason: format!("HTTP {}", status.as_u16()),
                retry_after,
            });
        }
        if status.as_u16() == 401 || status.as_u16() == 403 {
            return Err(CallError::Fatal(format!(
                "the server refused the credentials (HTTP {}); set OPENAI_API_KEY or GRIFDATA_LLM_API_KEY to a valid key",
                status.as_u16()
            )));
        }
        if status.as_u16() == 400 && schema_items.is_some() {
            return Err(CallError::NoStructuredOutput(self.redact(&text)));
        }
        if !status.is_success() {
            return Err(CallError::Fatal(format!(
                "the server rejected the request (HTTP {}): {}; check the model name and the base URL",
                status.as_u16(),
                self.redact(&text)
            )));
        }
        let reply: Reply = serde_json::from_str(&text).map_err(|_| CallError::Retryable {
            reason: "malformed JSON reply".to_owned(),
            retry_after: None,
        })?;
        let content = reply
            .choices
            .into_iter()
            .next()
            .and_then(|c| c.message.content)
            .ok_or_else(|| CallError::Retryable {
                reason: "reply without choices[0].message.content".to_owned(),
                retry_after: None,
            })?;
        // The key never leaves through a reply either (a proxy or model echoing it).
        let content = self
            .settings
            .api_key
            .as_ref()
            .map_or(content.clone(), |k| k.redact(&content));
        let usage = reply.usage.map_or_else(Usage::default, |u| Usage {
            prompt_tokens: u.prompt_tokens.unwrap_or(0),
            completion_tokens: u.completion_tokens.unwrap_or(0),
        });
        Ok((content, usage))
    }

    /// The wait before try `attempt` (1-based count of failures so far): exponential with
    /// jitter in [50%, 100%], or the server's `Retry-After` when longer.
    #[must_use]
    pub fn backoff(
        &self,
        failures: u32,
        retry_after: Option<Duration>,
        jitter_seed: u64,
    ) -> Duration {
        let exponential = self
            .settings
            .backoff_base
            .saturating_mul(1 << failures.saturating_sub(1).min(16));
        let jitter = 0.5 + (jitter_seed % 1000) as f64 / 2000.0;
        let wait = exponential
            .mul_f64(jitter)
            .max(retry_after.unwrap_or_default());
        wait.min(self.settings.backoff_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_never_print() {
        let key = ApiKey::new("sk-secret-123").unwrap();
        assert_eq!(format!("{key:?}"), "ApiKey(<redacted>)");
        let settings = OpenAiSettings::new("http://127.0.0.1:9/v1/", "m", Some(key.clone()));
        assert!(!format!("{settings:?}").contains("sk-secret"));
        assert_eq!(
            key.redact("Incorrect API key provided: sk-secret-123."),
            "Incorrect API key provided: <redacted>."
        );
        assert!(ApiKey::new("  ").is_none());
    }

    #[test]
    fn backoff_grows_and_honours_retry_after() {
        let client = Client::new(OpenAiSettings::new("http://127.0.0.1:9/v1", "m", None)).unwrap();
        let first = client.backoff(1, None, 999);
        let third = client.backoff(3, None, 999);
        assert!(first <= Duration::from_millis(500) && first >= Duration::from_millis(250));
        assert!(third >= first * 3);
        assert_eq!(
            client.backoff(1, Some(Duration::from_secs(2)), 0),
            Duration::from_secs(2)
        );
        assert_eq!(
            client.backoff(30, Some(Duration::from_mins(50)), 0),
            Duration::from_secs(30)
        );
        assert_eq!(client.settings().host(), "127.0.0.1:9");
        assert!(Client::new(OpenAiSettings::new("ftp://x/v1", "m", None)).is_err());
    }
}
