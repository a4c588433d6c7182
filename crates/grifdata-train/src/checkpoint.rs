//! Checkpoints as safetensors: the parameters under their names, the `AdamW` moments under
//! `adam.m.<name>` / `adam.v.<name>`, and the step, model config and optimizer config in the
//! metadata. Written to a temporary file and renamed.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Result, TrainError, io};
use crate::model::{Model, ModelConfig, Tensor};
use crate::optim::{AdamW, OptimConfig};

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `tensors` under their names (and, with `optim`, the optimizer's moments of the
/// tensors it updates, in its order: all of them, or those not frozen, which
/// [`Stored::fill`] finds again by their stored moments) with `meta` and the step in the
/// metadata, to a temporary file renamed into place.
pub(crate) fn save_tensors(
    path: &Path,
    tensors: &[&Tensor],
    optim: Option<(&AdamW, &[&Tensor])>,
    step: u64,
    mut meta: HashMap<String, String>,
) -> Result<()> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone(), bytes(&t.data)))
        .collect();
    if let Some((o, optimized)) = optim {
        debug_assert_eq!(
            o.m.len(),
            optimized.len(),
            "one moment pair per optimized tensor"
        );
        for (i, t) in optimized.iter().enumerate() {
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
    meta.insert("step".to_owned(), step.to_string());
    if let Some((o, _)) = optim {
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

/// A checkpoint file read into memory: its metadata, then its tensors by name.
pub(crate) struct Stored {
    path: std::path::PathBuf,
    data: Vec<u8>,
    /// The metadata.
    pub(crate) meta: HashMap<String, String>,
}

impl Stored {
    pub(crate) fn open(path: &Path) -> Result<Self> {
        let data = std::fs::read(path).map_err(io("read", path))?;
        let (_, meta) = SafeTensors::read_metadata(&data).map_err(|e| TrainError::Checkpoint {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let meta = meta.metadata().clone().unwrap_or_default();
        Ok(Stored {
            path: path.to_path_buf(),
            data,
            meta,
        })
    }

    pub(crate) fn bad(&self, message: String) -> TrainError {
        TrainError::Checkpoint {
            path: self.path.clone(),
            message,
        }
    }

    /// A metadata entry parsed as JSON.
    pub(crate) fn json<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<T> {
        self.meta
            .get(key)
            .and_then(|c| serde_json::from_str(c).ok())
            .ok_or_else(|| {
                self.bad(format!(
                    "no {key} in the metadata; not a grifdata checkpoint of this kind"
                ))
            })
    }

    /// The step the checkpoint was taken after.
    pub(crate) fn step(&self) -> u64 {
        self.meta
            .get("step")
            .and_then(|s| s.parse().ok())
            .unwrap_or(0)
    }

    fn read(&self, tensors: &SafeTensors<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let t = tensors
            .tensor(name)
            .map_err(|_| self.bad(format!("tensor {name} is missing")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape {
            return Err(self.bad(format!(
                "tensor {name} is {:?} {:?}, expected F32 {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }

    /// The tensor `name` when the file has it (checked to be F32 of `shape`).
    pub(crate) fn optional(&self, name: &str, shape: &[usize]) -> Result<Option<Vec<f32>>> {
        let stored = SafeTensors::deserialize(&self.data).map_err(|e| self.bad(e.to_string()))?;
        if stored.tensor(name).is_err() {
            return Ok(None);
        }
        self.read(&stored, name, shape).map(Some)
    }

    /// Fills every tensor of `tensors` from the file by name and shape; returns the
    /// optimizer when the file has its moments, over the leading tensors that have them.
    pub(crate) fn fill(&self, tensors: &mut [&mut Tensor]) -> Result<Option<AdamW>> {
        let stored = SafeTensors::deserialize(&self.data).map_err(|e| self.bad(e.to_string()))?;
        for t in tensors.iter_mut() {
            t.data = self.read(&stored, &t.name, &t.shape)?;
        }
        let Some(oc) = self
            .meta
            .get("optim_config")
            .and_then(|c| serde_json::from_str::<OptimConfig>(c).ok())
        else {
            return Ok(None);
        };
        // The optimized tensors are those stored with moments, in the list's order.
        let optimized: Vec<&Tensor> = tensors
            .iter()
            .filter(|t| stored.tensor(&format!("adam.m.{}", t.name)).is_ok())
            .map(|t| &**t)
            .collect();
        let sizes: Vec<usize> = optimized.iter().map(|t| t.data.len()).collect();
        let mut o = AdamW::new(oc, &sizes);
        for (i, t) in optimized.iter().enumerate() {
            o.m[i] = self.read(&stored, &format!("adam.m.{}", t.name), &t.shape)?;
            o.v[i] = self.read(&stored, &format!("adam.v.{}", t.name), &t.shape)?;
        }
        o.t = self
            .meta
            .get("optim_t")
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| self.step());
        Ok(Some(o))
    }
}

/// Writes `model` (and `optim` when given) at `step` to `path`.
pub fn save(path: &Path, model: &Model, optim: Option<&AdamW>, step: u64) -> Result<()> {
    let meta = HashMap::from([(
        "model_config".to_owned(),
        serde_json::to_string(&model.config).unwrap_or_default(),
    )]);
    let tensors: Vec<&Tensor> = model.params.iter().collect();
    save_tensors(path, &tensors, optim.map(|o| (o, &tensors[..])), step, meta)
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
    let stored = Stored::open(path)?;
    let config: ModelConfig = stored.json("model_config")?;
    let mut model = Model::new(config, 0);
    let mut tensors: Vec<&mut Tensor> = model.params.iter_mut().collect();
    let optim = stored.fill(&mut tensors)?;
    Ok(Loaded {
        model,
        optim,
        step: stored.step(),
    })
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
