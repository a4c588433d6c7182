//! The pickle reader on the real BridgeData-style pickles of the test data (written by
//! Python 3.11 pickle protocol 4 with numpy 1.26 arrays).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use std::path::{Path, PathBuf};

use grifdata_ingest::pickle::{PickleError, Value, load};

fn testdata() -> PathBuf {
    grifdata_testdata::root()
}

fn traj(relative: &str) -> PathBuf {
    testdata().join("bridge_raw").join(relative)
}

const TELEOP: &str = "bridge_data_v2/fixture_toykitchen1/put_cup_in_sink/01/2024-03-05_10-15-30/raw/traj_group0/traj0";
const SCRIPTED: &str =
    "scripted/fixture_tabletop2/pnp_random_objects/00/2024-03-06_16-02-11/raw/traj_group0/traj0";

#[test]
fn obs_dict_gives_full_state_arrays() {
    for (relative, steps) in [(TELEOP, 16), (SCRIPTED, 18)] {
        let obs = load(&std::fs::read(traj(relative).join("obs_dict.pkl")).unwrap()).unwrap();
        let full_state = obs.get("full_state").and_then(Value::as_array).unwrap();
        assert_eq!(full_state.shape, vec![steps, 7], "{relative}");
        assert_eq!((full_state.dtype.kind, full_state.dtype.size), ('f', 8));
        let values = full_state.to_f64();
        assert_eq!(
            values,
            obs.get("state").unwrap().to_f64_vec().unwrap(),
            "state equals full_state"
        );
        assert!(values.iter().all(|v| v.is_finite()));
        assert_eq!(
            obs.get("eef_transform")
                .and_then(Value::as_array)
                .unwrap()
                .shape,
            vec![steps, 4, 4]
        );
        // time_stamp: a Python list for teleop, an array for scripted; both read as numbers.
        let time_stamp = obs.get("time_stamp").unwrap();
        assert_eq!(time_stamp.to_f64_vec().unwrap().len(), steps);
        assert_eq!(matches!(time_stamp, Value::List(_)), relative == TELEOP);
    }
}

#[test]
fn policy_out_gives_actions_and_policy_type() {
    let policy = load(&std::fs::read(traj(TELEOP).join("policy_out.pkl")).unwrap()).unwrap();
    let Value::List(steps) = policy else {
        panic!("policy_out is a list")
    };
    assert_eq!(steps.len(), 15);
    for step in &steps {
        assert_eq!(
            step.get("actions").and_then(Value::as_array).unwrap().shape,
            vec![7]
        );
        assert_eq!(
            step.get("policy_type").and_then(Value::as_str),
            Some("VRTeleopPolicy")
        );
    }
    let agent = load(&std::fs::read(traj(TELEOP).join("agent_data.pkl")).unwrap()).unwrap();
    assert_eq!(agent.get("traj_ok"), Some(&Value::Bool(true)));
    assert_eq!(agent.get("term_t").and_then(Value::as_f64), Some(15.0));
}

#[test]
fn a_truncated_pickle_is_an_error_not_a_crash() {
    let path = testdata().join("corrupt/bridge_truncated_pkl");
    let bad = walk(&path)
        .into_iter()
        .find(|p| p.ends_with("traj1/obs_dict.pkl"))
        .unwrap();
    let error = load(&std::fs::read(bad).unwrap()).unwrap_err();
    assert!(matches!(error, PickleError::Truncated { .. }), "{error}");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}

/// One case of `pickles/expected-numpyN.json` against the loaded value.
fn check_case(file: &str, name: &str, got: &Value, expected: &serde_json::Value) {
    if let Some(items) = expected.as_array() {
        let Value::List(values) = got else {
            panic!("{file} {name}: expected a list, got {got:?}");
        };
        assert_eq!(values.len(), items.len(), "{file} {name}");
        for (i, (v, e)) in values.iter().zip(items).enumerate() {
            check_case(file, &format!("{name}[{i}]"), v, e);
        }
        return;
    }
    let want: Vec<f64> = expected["values"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let shape: Vec<usize> = expected["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    if expected["scalar"].as_bool().unwrap() {
        assert_eq!(got.as_f64(), Some(want[0]), "{file} {name}: {got:?}");
        return;
    }
    let array = got
        .as_array()
        .unwrap_or_else(|| panic!("{file} {name}: not an array: {got:?}"));
    assert_eq!(array.shape, shape, "{file} {name}");
    assert_eq!(array.to_f64(), want, "{file} {name}");
}

#[test]
fn numpy_1_and_2_pickles_of_every_protocol_read_to_the_same_values() {
    let dir = testdata().join("pickles");
    for major in [1, 2] {
        let expected: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("expected-numpy{major}.json"))).unwrap(),
        )
        .unwrap();
        let cases = expected["cases"].as_object().unwrap();
        assert!(cases.len() >= 14);
        for protocol in 2..=5 {
            let file = format!("numpy{major}_protocol{protocol}.pkl");
            let value = load(&std::fs::read(dir.join(&file)).unwrap())
                .unwrap_or_else(|e| panic!("{file}: {e}"));
            for (name, want) in cases {
                let got = value
                    .get(name)
                    .unwrap_or_else(|| panic!("{file}: no {name}"));
                check_case(&file, name, got, want);
            }
        }
    }
    // The two numpy versions pickle the same values.
    let one = std::fs::read_to_string(dir.join("expected-numpy1.json")).unwrap();
    let two = std::fs::read_to_string(dir.join("expected-numpy2.json")).unwrap();
    let cases =
        |text: &str| serde_json::from_str::<serde_json::Value>(text).unwrap()["cases"].clone();
    assert_eq!(cases(&one), cases(&two));
}

#[test]
fn numpy_2_protocol_5_uses_frombuffer_and_an_out_of_band_buffer_is_refused() {
    let bytes = std::fs::read(testdata().join("pickles/numpy2_protocol5.pkl")).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    assert!(text.contains("numpy._core.numeric") && text.contains("_frombuffer"));
    // NEXT_BUFFER (0x97) in place of the first in-band buffer (BYTEARRAY8, 0x96 + 8 bytes).
    let at = bytes.iter().position(|b| *b == 0x96).unwrap();
    let n = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
    let mut out_of_band = bytes[..at].to_vec();
    out_of_band.push(0x97);
    out_of_band.extend_from_slice(&bytes[at + 9 + n..]);
    let error = load(&out_of_band).unwrap_err().to_string();
    assert!(error.contains("out-of-band"), "{error}");
    // Everything outside the allow-list stays refused by name.
    let at = bytes.windows(11).position(|w| w == b"_frombuffer").unwrap();
    let mut evil = bytes.clone();
    evil[at] = b'x';
    match load(&evil) {
        Err(PickleError::ForbiddenGlobal { module, name }) => {
            assert_eq!(
                (module.as_str(), name.as_str()),
                ("numpy._core.numeric", "xfrombuffer")
            );
        }
        other => panic!("{other:?}"),
    }
}
