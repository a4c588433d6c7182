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
