//! Instruction text files: BridgeData's `lang.txt` and the sidecar files of logs
//! (`{stem}.lang.txt` by default). One instruction per line; the first is the task, the
//! others are further phrasings; empty lines and `confidence:` lines are not instructions.

/// The instruction lines of a `lang.txt`: non-empty, `confidence:` lines dropped. The first is
/// the task, the rest are variants.
#[must_use]
pub fn instruction_lines(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.to_lowercase().starts_with("confidence"))
        .map(str::to_owned)
        .collect()
}

/// The task and its variants from a file's text; `None` when it has no instruction line.
#[must_use]
pub fn task_and_variants(text: &str) -> Option<(String, Vec<String>)> {
    let mut lines = instruction_lines(text);
    (!lines.is_empty()).then(|| {
        let first = lines.remove(0);
        (first, lines)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lang_txt_rules() {
        let lines = instruction_lines(
            "put the cup in the sink\nconfidence: 1\n\nplace the cup into the sink\n",
        );
        assert_eq!(
            lines,
            ["put the cup in the sink", "place the cup into the sink"]
        );
        let (task, variants) = task_and_variants("a\nb\n").unwrap();
        assert_eq!((task.as_str(), variants), ("a", vec!["b".to_owned()]));
        assert!(task_and_variants("confidence: 0.5\n\n").is_none());
    }
}
