//! Checkpoints as safetensors: the parameters under their names, the AdamW moments under
//! `adam.m.<name>` / `adam.v.<name>`, and the step, model config and optimizer config in the
//! metadata. Written to a temporary file and renamed.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Result, TrainError, io};
use crate::model::{Model, ModelConfig};
use crate::optim::{AdamW, OptimConfig};

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `model` (and `optim` when given) at `step` to `path`.
pub fn save(path: &Path, model: &Model, optim: Option<&AdamW>, step: u64) -> Result<()> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = model
        .params
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone(), bytes(&t.data)))
        .collect();
    if let Some(o) = optim {
        for (i, t) in model.params.iter().enumerate() {
            owned.push((
                format!("adam.m.{}", t.name),
                t.shape.clone(),
                bytes(&o.m[i]),
            ));
            owned.push((
                format!("adam.v.{}", t.name),
                t.shape.clone(),
                bytes(&o.v[i]),
            ));
        }
    }
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let views: Vec<(String, TensorView<'_>)> = owned
        .iter()
        .map(|(n, s, b)| {
            TensorView::new(Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| bad(e.to_string()))
        })
        .collect::<Result<_>>()?;
    let mut meta = HashMap::new();
    meta.insert("step".to_owned(), step.to_string());
    meta.insert(
        "model_config".to_owned(),
        serde_json::to_string(&model.config).unwrap_or_default(),
    );
    if let Some(o) = optim {
        meta.insert(
            "optim_config".to_owned(),
            serde_json::to_string(&o.config).unwrap_or_default(),
        );
        meta.insert("optim_t".to_owned(), o.t.to_string());
    }
    let data = safetensors::tensor::serialize(views, Some(meta)).map_err(|e| bad(e.to_string()))?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, data).map_err(io("write", &tmp))?;
    std::fs::rename(&tmp, path).map_err(io("rename", &tmp))
}

/// A loaded checkpoint.
pub struct Loaded {
    /// The model.
    pub model: Model,
    /// Optimizer state when the file has it.
    pub optim: Option<AdamW>,
    /// Step the checkpoint was taken after.
    pub step: u64,
}

/// Reads a checkpoint written by [`save`].
pub fn load(path: &Path) -> Result<Loaded> {
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let data = std::fs::read(path).map_err(io("read", path))?;
    let (_, meta) = SafeTensors::read_metadata(&data).map_err(|e| bad(e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let config: ModelConfig = meta
        .get("model_config")
        .and_then(|c| serde_json::from_str(c).ok())
        .ok_or_else(|| bad("no model_config in the metadata; not a grifdata checkpoint".into()))?;
    let step = meta.get("step").and_then(|s| s.parse().ok()).unwrap_or(0);
    let tensors = SafeTensors::deserialize(&data).map_err(|e| bad(e.to_string()))?;
    let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
        let t = tensors
            .tensor(name)
            .map_err(|_| bad(format!("tensor {name} is missing")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape {
            return Err(bad(format!(
                "tensor {name} is {:?} {:?}, expected F32 {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    let mut model = Model::new(config, 0);
    for t in &mut model.params {
        t.data = read(&t.name, &t.shape)?;
    }
    let optim = match meta
        .get("optim_config")
        .and_then(|c| serde_json::from_str::<OptimConfig>(c).ok())
    {
        Some(oc) => {
            let sizes: Vec<usize> = model.params.iter().map(|t| t.data.len()).collect();
            let mut o = AdamW::new(oc, &sizes);
            for (i, t) in model.params.iter().enumerate() {
                o.m[i] = read(&format!("adam.m.{}", t.name), &t.shape)?;
                o.v[i] = read(&format!("adam.v.{}", t.name), &t.shape)?;
            }
            o.t = meta
                .get("optim_t")
                .and_then(|s| s.parse().ok())
                .unwrap_or(step);
            Some(o)
        }
        None => None,
    };
    Ok(Loaded { model, optim, step })
}

/// Copies the image tower of a pretrained checkpoint (every `image.*` tensor) into `model`.
pub fn load_image_tower(model: &mut Model, path: &Path) -> Result<()> {
    let loaded = load(path)?;
    let bad = |message: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    if model.config.clip.is_some() {
        return Err(bad(
            "a pretrained image tower is grif-small's conv tower; it cannot start CLIP's".into(),
        ));
    }
    let mut copied = 0;
    for t in model
        .params
        .iter_mut()
        .filter(|t| t.name.starts_with("image."))
    {
        let src = loaded
            .model
            .params
            .iter()
            .find(|s| s.name == t.name)
            .ok_or_else(|| bad(format!("it has no tensor {}", t.name)))?;
        if src.shape != t.shape {
            return Err(bad(format!(
                "its {} is {:?}, this run's is {:?} (pretrain with the same task input)",
                t.name, src.shape, t.shape
            )));
        }
        t.data.clone_from(&src.data);
        copied += 1;
    }
    if copied == 0 {
        return Err(bad("it has no image tower tensors".into()));
    }
    Ok(())
}
