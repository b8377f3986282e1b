//! Intermediate tensors of a DA3 forward, downloaded when asked for (tests, debugging), under
//! the names of the golden files (`backbone.block3`, `head.resize0`, `cam.pose_enc`, ...;
//! the nested model's branches prefixed `anyview.` and `metric.`).

use tc3r_gpu::{Backend, TensorLike};

use super::io::Stages;
use crate::error::Result;

/// Collects stages when enabled; a disabled tracer costs nothing (no downloads).
pub(crate) struct Tracer {
    on: bool,
    prefix: String,
    pub stages: Stages,
}

impl Tracer {
    pub fn new(on: bool) -> Self {
        Tracer {
            on,
            prefix: String::new(),
            stages: Stages::new(),
        }
    }

    pub fn on(&self) -> bool {
        self.on
    }

    /// Names from here on start with `prefix` (`"anyview."`; `""` for none).
    pub fn set_prefix(&mut self, prefix: &str) {
        self.prefix = prefix.to_string();
    }

    /// Record host values.
    pub fn host(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        if self.on {
            self.stages
                .insert(format!("{}{name}", self.prefix), (shape.to_vec(), data.to_vec()));
        }
    }

    /// Record a backend tensor.
    pub fn put<B: Backend>(&mut self, be: &B, name: &str, t: &B::Tensor) -> Result<()> {
        if self.on {
            let data = be.download(t)?;
            self.host(name, t.shape(), &data);
        }
        Ok(())
    }

    /// Record one view's piece of a stage whose first axis is the view: the pieces of views
    /// 0, 1, .. are concatenated in the order they come.
    pub fn put_view<B: Backend>(&mut self, be: &B, name: &str, t: &B::Tensor) -> Result<()> {
        if self.on {
            let data = be.download(t)?;
            self.host_view(name, t.shape(), &data);
        }
        Ok(())
    }

    /// [`Tracer::put_view`] of host values: one view's `shape` (first axis 1).
    pub fn host_view(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        if self.on {
            let key = format!("{}{name}", self.prefix);
            let e = self.stages.entry(key).or_insert_with(|| {
                let mut s = shape.to_vec();
                s[0] = 0;
                (s, Vec::new())
            });
            e.0[0] += shape[0];
            e.1.extend_from_slice(data);
        }
    }
}
