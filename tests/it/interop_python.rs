//! grifdata's output as pyarrow, pandas and Hugging Face `datasets` see it.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use serde_json::Value;

#[test]
fn python_tools_load_what_the_writer_produces() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("ds");
    support::write_sample_dataset(&dataset, 7, 9);
    let stdout = support::run_python("check_dataset.py", &[&dataset]);
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();

    let frames: u64 = (0..7).map(|e| 9 + e % 3).sum();
    assert_eq!(seen["rows"], frames);
    assert_eq!(seen["hf_rows"], seen["rows"]);
    assert_eq!(seen["episodes"], 7);
    // Unlabeled episodes use the reserved empty task; pandas returns strings, not numbers.
    assert_eq!(
        seen["tasks_index"],
        serde_json::json!(["pick up the red block", "open the drawer", ""])
    );
    assert_eq!(seen["task_of_index_0"], "pick up the red block");
    assert_eq!(seen["image_type"], "JpegImageFile");
    assert_eq!(seen["image_size"], serde_json::json!([64, 48]));
    assert_eq!(seen["image_mode"], "RGB");
    assert_eq!(seen["state_feature"], "List(Value('float32'), length=7)");
    assert_eq!(seen["stats_features"], 9);
}
