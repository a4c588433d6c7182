//! The policy's action error on the held-out episodes ([`action_error`]): told the task as
//! in a rollout, every frame but the last, against the recorded action.

use std::collections::HashMap;

use super::model::PolicyModel;
use crate::data::FrameCache;
use crate::error::{Result, TrainError};
use crate::heldout::HeldOut;

/// The policy's squared action error per component over every frame but the last of the
/// held-out episodes (`cache`, `actions` and, for a policy that takes them, `raw_states`
/// hold them all), normalized by the action's standard deviation.
pub(super) fn action_error(
    model: &PolicyModel,
    cache: &FrameCache,
    actions: &HashMap<(u64, u32), Vec<f32>>,
    raw_states: &HashMap<(u64, u32), Vec<f32>>,
    heldout: &HeldOut,
) -> Result<Vec<f64>> {
    let d = model.action_mean.len();
    let mut sums = vec![0.0f64; d];
    let mut count = 0u64;
    let (w, h) = (cache.width, cache.height);
    for (k, &(e, last)) in heldout.episodes.iter().enumerate() {
        let get = |f: u32| {
            cache.get(e, f).ok_or_else(|| {
                TrainError::Data(format!("frame {f} of held-out episode {e} was not loaded"))
            })
        };
        let z = if model.method.follows_language() {
            model.instruction_embeddings(&[heldout.instructions[k].as_str()])?
        } else {
            model.goal_embeddings(&[(get(0)?, get(last)?)], w, h)
        };
        let frames: Vec<&[u8]> = (0..last).map(get).collect::<Result<_>>()?;
        if frames.is_empty() {
            continue;
        }
        let states: Vec<Vec<f64>> = (0..last)
            .map(|f| {
                raw_states
                    .get(&(e, f))
                    .map(|s| s.iter().map(|v| f64::from(*v)).collect())
                    .unwrap_or_default()
            })
            .collect();
        let z: Vec<f32> = std::iter::repeat_n(z, frames.len()).flatten().collect();
        let starts = vec![get(0)?; frames.len()];
        let predicted = model.predict(&frames, &starts, w, h, &z, &states);
        for (f, p) in predicted.iter().enumerate() {
            let truth = actions.get(&(e, f as u32)).ok_or_else(|| {
                TrainError::Data(format!("held-out episode {e} frame {f} has no action"))
            })?;
            for i in 0..d {
                let std = f64::from(model.action_std[i]);
                sums[i] += ((p[i] - f64::from(truth[i])) / std).powi(2);
            }
            count += 1;
        }
    }
    Ok(sums.iter().map(|s| s / count.max(1) as f64).collect())
}
