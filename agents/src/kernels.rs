//! Fused CPU kernels as candle in-place ops, for the inner loop of training.
//!
//! candle's generic ops allocate a tensor per op and make one pass per op;
//! `tanh(x W^T + b)` is then three passes and two allocations, and its
//! backward `dh * (1 - h^2)` four. These kernels do each in one pass over the
//! matmul's fresh output, in place.

use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor};

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: needs a contiguous tensor");
    };
    Ok(&s.as_slice::<f32>()?[start..end])
}

fn slice_mut<'a>(s: &'a mut CpuStorage, l: &Layout, what: &str) -> Result<&'a mut [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: needs a contiguous tensor");
    };
    match s {
        CpuStorage::F32(v) => Ok(&mut v[start..end]),
        _ => candle_core::bail!("{what}: needs f32"),
    }
}

/// `z <- act(z + b)` row by row, `b` broadcast over rows.
struct BiasAct {
    tanh: bool,
}

impl InplaceOp2 for BiasAct {
    fn name(&self) -> &'static str {
        if self.tanh {
            "bias-tanh"
        } else {
            "bias-add"
        }
    }
    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dst_l: &Layout,
        b: &CpuStorage,
        b_l: &Layout,
    ) -> Result<()> {
        let b = slice(b, b_l, self.name())?;
        let z = slice_mut(dst, dst_l, self.name())?;
        if b.is_empty() || z.len() % b.len() != 0 {
            candle_core::bail!(
                "{}: {} values for a bias of {}",
                self.name(),
                z.len(),
                b.len()
            );
        }
        for row in z.chunks_exact_mut(b.len()) {
            if self.tanh {
                for (v, &bi) in row.iter_mut().zip(b) {
                    *v = (*v + bi).tanh();
                }
            } else {
                for (v, &bi) in row.iter_mut().zip(b) {
                    *v += bi;
                }
            }
        }
        Ok(())
    }
}

/// In place: `z <- tanh(z + b)`.
pub fn bias_tanh_(z: &Tensor, b: &Tensor) -> Result<()> {
    z.inplace_op2(b, &BiasAct { tanh: true })
}

/// In place: `z <- z + b`.
pub fn bias_add_(z: &Tensor, b: &Tensor) -> Result<()> {
    z.inplace_op2(b, &BiasAct { tanh: false })
}

/// `dh <- dh * (1 - h^2)`: the gradient through `h = tanh(z)`.
struct TanhBackward;

impl InplaceOp2 for TanhBackward {
    fn name(&self) -> &'static str {
        "tanh-backward"
    }
    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dst_l: &Layout,
        h: &CpuStorage,
        h_l: &Layout,
    ) -> Result<()> {
        let h = slice(h, h_l, self.name())?;
        let d = slice_mut(dst, dst_l, self.name())?;
        if h.len() != d.len() {
            candle_core::bail!(
                "tanh-backward: {} gradients for {} activations",
                d.len(),
                h.len()
            );
        }
        for (g, &y) in d.iter_mut().zip(h) {
            *g *= 1.0 - y * y;
        }
        Ok(())
    }
}

/// In place: `dh <- dh * (1 - h^2)`.
pub fn tanh_backward_(dh: &Tensor, h: &Tensor) -> Result<()> {
    dh.inplace_op2(h, &TanhBackward)
}

/// Reads a contiguous f32 tensor without copying and hands it to `f`.
pub fn with_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        candle_core::Storage::Cpu(s) => Ok(f(slice(s, layout, "read")?)),
        _ => candle_core::bail!("with_slice: needs a cpu tensor"),
    }
}

/// `f(dst, src)` on two contiguous f32 tensors, `dst` in place.
struct Zip<F: Fn(&mut [f32], &[f32])> {
    name: &'static str,
    f: F,
}

impl<F: Fn(&mut [f32], &[f32])> InplaceOp2 for Zip<F> {
    fn name(&self) -> &'static str {
        self.name
    }
    fn cpu_fwd(
        &self,
        dst: &mut CpuStorage,
        dst_l: &Layout,
        s: &CpuStorage,
        s_l: &Layout,
    ) -> Result<()> {
        let src = slice(s, s_l, self.name)?;
        let d = slice_mut(dst, dst_l, self.name)?;
        (self.f)(d, src);
        Ok(())
    }
}

/// Runs `f(dst, src)` over the data of `dst` (mutated in place) and `src`.
pub fn zip_mut(
    name: &'static str,
    dst: &Tensor,
    src: &Tensor,
    f: impl Fn(&mut [f32], &[f32]),
) -> Result<()> {
    dst.inplace_op2(src, &Zip { name, f })
}
