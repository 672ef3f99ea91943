//! Layers on the tape: conv, transposed conv, batch norm and linear, each owning
//! its named parameters (`<prefix>.conv.weight`, `<prefix>.bn.running_mean`, …).

use super::init::Init;
use crate::error::Result;
use crate::shape::{BatchNorm2d, Conv2d, ConvTranspose2d, Mode};
use crate::tape::Param;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;

/// Batch norm with γ, β and running statistics (`<prefix>.bn.*`).
pub struct BatchNorm {
    pub gamma: Param,
    pub beta: Param,
    pub running_mean: Tensor,
    pub running_var: Tensor,
    pub prefix: String,
}

impl BatchNorm {
    /// γ ~ N(1, 0.02), β = 0, running mean 0 and variance 1 (DCGAN, PyTorch).
    pub fn new(prefix: &str, c: usize, init: &mut Init) -> Result<Self> {
        Ok(BatchNorm {
            gamma: Param::new(format!("{prefix}.bn.weight"), init.bn_gamma(c)?),
            beta: Param::new(format!("{prefix}.bn.bias"), init.constant(&[c], 0.0)?),
            running_mean: init.constant(&[c], 0.0)?,
            running_var: init.constant(&[c], 1.0)?,
            prefix: prefix.to_string(),
        })
    }

    /// x: `[N, C, H, W]`.
    pub fn forward(&mut self, tape: &mut Tape, x: Var, mode: Mode) -> Result<Var> {
        let (g, b) = (tape.param(&self.gamma), tape.param(&self.beta));
        tape.batch_norm2d(x, g, b, &mut self.running_mean, &mut self.running_var, BatchNorm2d::default(), mode)
    }

    /// x: `[N, C, H, W]` → leaky ReLU (`slope` ≥ 0; 0: ReLU) of the normalised x, as one op.
    pub fn forward_act(&mut self, tape: &mut Tape, x: Var, mode: Mode, slope: f32) -> Result<Var> {
        let (g, b) = (tape.param(&self.gamma), tape.param(&self.beta));
        tape.batch_norm2d_act(
            x,
            g,
            b,
            &mut self.running_mean,
            &mut self.running_var,
            BatchNorm2d::default(),
            mode,
            slope,
        )
    }

    /// The running statistics by checkpoint name.
    pub fn buffers(&self) -> Vec<(String, &Tensor)> {
        vec![
            (format!("{}.bn.running_mean", self.prefix), &self.running_mean),
            (format!("{}.bn.running_var", self.prefix), &self.running_var),
        ]
    }

    /// Moves the running statistics to `backend` (after loading or on a backend switch).
    pub fn set_buffers(&mut self, mean: Tensor, var: Tensor) {
        self.running_mean = mean;
        self.running_var = var;
    }
}

/// A k4 s2 p1 convolution or transposed convolution with an optional bias (`<prefix>.conv.*`).
pub struct Conv {
    pub weight: Param,
    pub bias: Option<Param>,
    transposed: bool,
}

impl Conv {
    /// weight `[c_out, c_in, 4, 4]` (transposed: `[c_in, c_out, 4, 4]`) ~ N(0, 0.02), bias 0.
    pub fn new(prefix: &str, c_in: usize, c_out: usize, transposed: bool, bias: bool, init: &mut Init) -> Result<Self> {
        let shape = if transposed { [c_in, c_out, 4, 4] } else { [c_out, c_in, 4, 4] };
        Ok(Conv {
            weight: Param::new(format!("{prefix}.conv.weight"), init.weight(&shape)?),
            bias: if bias {
                Some(Param::new(format!("{prefix}.conv.bias"), init.constant(&[c_out], 0.0)?))
            } else {
                None
            },
            transposed,
        })
    }

    /// Halves (conv) or doubles (transposed) H and W.
    pub fn forward(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let w = tape.param(&self.weight);
        let b = self.bias.as_ref().map(|b| tape.param(b));
        if self.transposed {
            tape.conv_transpose2d(x, w, b, ConvTranspose2d::new(2, 1, 0))
        } else {
            tape.conv2d(x, w, b, Conv2d::new(2, 1))
        }
    }

    pub fn params(&self) -> Vec<Param> {
        std::iter::once(self.weight.clone()).chain(self.bias.clone()).collect()
    }
}

/// Fully connected, weight `[out, in]` ~ N(0, 0.02), bias 0 (`<prefix>.weight|bias`).
pub struct Linear {
    pub weight: Param,
    pub bias: Param,
}

impl Linear {
    pub fn new(prefix: &str, fan_in: usize, fan_out: usize, init: &mut Init) -> Result<Self> {
        Ok(Linear {
            weight: Param::new(format!("{prefix}.weight"), init.weight(&[fan_out, fan_in])?),
            bias: Param::new(format!("{prefix}.bias"), init.constant(&[fan_out], 0.0)?),
        })
    }

    /// x: `[N, in]` → `[N, out]`.
    pub fn forward(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let (w, b) = (tape.param(&self.weight), tape.param(&self.bias));
        tape.linear(x, w, Some(b))
    }

    pub fn params(&self) -> Vec<Param> {
        vec![self.weight.clone(), self.bias.clone()]
    }
}
