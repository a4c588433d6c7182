//! Parameters: named tensors in one list per network, the typed handles that say where a
//! layer's tensors sit in it, the seeded initializer that fills them, and the parameter-
//! gradient steps every network shares (a linear map's, a norm's affine).

use crate::gemm::{linear, linear_backward};
use crate::nn::layer_norm_backward;

/// A named tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Name (also the safetensors key).
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// Number of values in `params`.
pub(crate) fn parameter_count(params: &[Tensor]) -> usize {
    params.iter().map(|t| t.data.len()).sum()
}

/// Zeroed gradients shaped like `params`.
pub(crate) fn zero_grads(params: &[Tensor]) -> Vec<Vec<f32>> {
    params.iter().map(|t| vec![0.0; t.data.len()]).collect()
}

/// A linear map `x W + b`: where its weight (`in x out`) and bias sit; CLIP's projections
/// have no bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Linear {
    pub(crate) w: usize,
    pub(crate) b: Option<usize>,
}

impl Linear {
    /// `rows x k` inputs to `rows x n` outputs.
    pub(crate) fn forward(
        self,
        params: &[Tensor],
        x: &[f32],
        rows: usize,
        k: usize,
        n: usize,
    ) -> Vec<f32> {
        match self.b {
            Some(b) => linear(x, &params[self.w].data, &params[b].data, rows, k, n),
            None => linear(x, &params[self.w].data, &vec![0.0; n], rows, k, n),
        }
    }

    /// Adds the weight and bias gradients for `dy` to `grads`, and writes the input's into
    /// `dx` when asked.
    #[allow(clippy::too_many_arguments, reason = "shapes and outputs")]
    pub(crate) fn backward(
        self,
        params: &[Tensor],
        grads: &mut [Vec<f32>],
        x: &[f32],
        dy: &[f32],
        rows: usize,
        k: usize,
        n: usize,
        dx: Option<&mut [f32]>,
    ) {
        let mut gw = std::mem::take(&mut grads[self.w]);
        let mut gb = match self.b {
            Some(b) => std::mem::take(&mut grads[b]),
            None => vec![0.0; n],
        };
        linear_backward(
            x,
            &params[self.w].data,
            dy,
            rows,
            k,
            n,
            &mut gw,
            &mut gb,
            dx,
        );
        grads[self.w] = gw;
        if let Some(b) = self.b {
            grads[b] = gb;
        }
    }

    /// [`Linear::backward`] returning the input's gradient (`rows x k`): a tower's last step
    /// back from its embedding to its pooled features.
    #[allow(clippy::too_many_arguments, reason = "shapes")]
    pub(crate) fn backward_to_input(
        self,
        params: &[Tensor],
        grads: &mut [Vec<f32>],
        x: &[f32],
        dy: &[f32],
        rows: usize,
        k: usize,
        n: usize,
    ) -> Vec<f32> {
        let mut dx = vec![0.0; rows * k];
        self.backward(params, grads, x, dy, rows, k, n, Some(&mut dx));
        dx
    }
}

/// A normalization's affine (layer or group norm): scale and shift per channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Norm {
    pub(crate) weight: usize,
    pub(crate) bias: usize,
}

impl Norm {
    /// Backward of a layer norm over rows of `d` whose forward pass kept `cache` (output,
    /// normalized input, reciprocal std): adds the affine's gradients to `grads` and the
    /// input's to `dx`.
    pub(crate) fn layer_backward(
        self,
        params: &[Tensor],
        grads: &mut [Vec<f32>],
        dy: &[f32],
        cache: &(Vec<f32>, Vec<f32>, Vec<f32>),
        d: usize,
        dx: &mut [f32],
    ) {
        let (mut gg, mut gb) = (
            std::mem::take(&mut grads[self.weight]),
            std::mem::take(&mut grads[self.bias]),
        );
        layer_norm_backward(
            dy,
            &cache.1,
            &cache.2,
            &params[self.weight].data,
            d,
            dx,
            &mut gg,
            &mut gb,
        );
        grads[self.weight] = gg;
        grads[self.bias] = gb;
    }
}

/// A convolution's weight (`out x in x 3 x 3`) and bias.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Conv {
    pub(crate) w: usize,
    pub(crate) b: usize,
}

/// Deterministic Gaussian initializer (Box-Muller on SplitMix64).
struct Init(grifdata_format::rng::Rng);

impl Init {
    fn normal(&mut self, std: f32) -> f32 {
        let u1 = self.0.unit().max(1e-12);
        let u2 = self.0.unit();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32 * std
    }
}

/// Parameters in the order they are added, each initialized as it is added: the order of
/// the calls is the checkpoint's tensor order and the initializer's stream.
pub(crate) struct Builder {
    pub(crate) params: Vec<Tensor>,
    init: Init,
}

impl Builder {
    /// An empty list whose initial values come from `seed` and `stream`.
    pub(crate) fn new(seed: u64, stream: u64) -> Self {
        Builder {
            params: Vec::new(),
            init: Init(grifdata_format::rng::Rng::new(seed, stream)),
        }
    }

    fn add(
        &mut self,
        name: String,
        shape: Vec<usize>,
        f: &mut dyn FnMut(&mut Init) -> f32,
    ) -> usize {
        let n = shape.iter().product();
        let init = &mut self.init;
        self.params.push(Tensor {
            name,
            shape,
            data: (0..n).map(|_| f(init)).collect(),
        });
        self.params.len() - 1
    }

    pub(crate) fn normal(&mut self, name: String, shape: Vec<usize>, std: f32) -> usize {
        self.add(name, shape, &mut |i| i.normal(std))
    }

    pub(crate) fn constant(&mut self, name: String, shape: Vec<usize>, v: f32) -> usize {
        self.add(name, shape, &mut |_| v)
    }

    /// A linear map `i -> o` stored `i x o`, Xavier-like, bias zero.
    pub(crate) fn linear(&mut self, name: &str, i: usize, o: usize) -> Linear {
        let w = self.normal(
            format!("{name}.weight"),
            vec![i, o],
            (1.0 / i as f32).sqrt(),
        );
        Linear {
            w,
            b: Some(self.constant(format!("{name}.bias"), vec![o], 0.0)),
        }
    }

    /// A linear map `i -> o` without bias, N(0, `std`) (CLIP's projections).
    pub(crate) fn linear_no_bias(&mut self, name: &str, i: usize, o: usize, std: f32) -> Linear {
        Linear {
            w: self.normal(format!("{name}.weight"), vec![i, o], std),
            b: None,
        }
    }

    /// A norm's affine over `d` channels: scale 1, shift 0.
    pub(crate) fn norm(&mut self, name: &str, d: usize) -> Norm {
        Norm {
            weight: self.constant(format!("{name}.weight"), vec![d], 1.0),
            bias: self.constant(format!("{name}.bias"), vec![d], 0.0),
        }
    }

    /// A 3x3 convolution `cin -> cout`, He init, bias zero.
    pub(crate) fn conv(&mut self, name: &str, cin: usize, cout: usize) -> Conv {
        let std = (2.0 / (cin * 9) as f32).sqrt();
        Conv {
            w: self.normal(format!("{name}.weight"), vec![cout, cin, 3, 3], std),
            b: self.constant(format!("{name}.bias"), vec![cout], 0.0),
        }
    }
}
