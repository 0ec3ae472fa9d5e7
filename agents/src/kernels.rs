//! Fused CPU kernels as candle in-place ops, for the inner loop of training.
//!
//! candle's generic ops allocate a tensor per op and make one pass per op;
//! `tanh(x W^T + b)` is then three passes and two allocations, and its
//! backward `dh * (1 - h^2)` four. These kernels do each in one pass over the
//! matmul's fresh output, in place.

use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor};

/// Defines `fn NAME(args)` whose body is compiled twice: for AVX2 + FMA,
/// used where the CPU has them (checked at run time), and portable. Both
/// builds do the same IEEE operations in the same order (Rust forms no fused
/// multiply-add by itself), so results are bit-identical either way.
macro_rules! simd_fn {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($a: $t),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn wide($($a: $t),*) $(-> $ret)? {
                    body($($a),*)
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has the features `wide` is compiled for.
                    return unsafe { wide($($a),*) };
                }
            }
            body($($a),*)
        }
    };
}
pub(crate) use simd_fn;

/// tanh as a rational function (the minimax approximation Eigen uses:
/// odd polynomial of degree 13 over even of degree 6, input clamped to
/// +-7.9053), accurate to a few float ulps and vectorisable, unlike libm's.
#[inline(always)]
pub fn fast_tanh(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x2 * (x2 * (x2 * (x2 * (x2 * (x2 * A13 + A11) + A9) + A7) + A5) + A3) + A1;
    let q = x2 * (x2 * (x2 * B6 + B4) + B2) + B0;
    x * p / q
}

simd_fn! {
    /// `z <- act(z + b)` on a `rows x b.len()` block of a row-major matrix
    /// of row stride `stride` (`z` starts at the block's first element);
    /// act is tanh or, for the head, the identity.
    pub fn bias_act_block(z: &mut [f32], stride: usize, rows: usize, b: &[f32], tanh: bool) {
        for r in 0..rows {
            let row = &mut z[r * stride..r * stride + b.len()];
            if tanh {
                for (v, &bi) in row.iter_mut().zip(b) {
                    *v = fast_tanh(*v + bi);
                }
            } else {
                for (v, &bi) in row.iter_mut().zip(b) {
                    *v += bi;
                }
            }
        }
    }
}

simd_fn! {
    /// `dh <- dh * (1 - h^2)` (the gradient through `h = tanh(z)`) on a
    /// `rows x cols` block of row stride `stride`; `d` and `h` start at
    /// the block's first element.
    pub fn tanh_backward_block(d: &mut [f32], h: &[f32], stride: usize, rows: usize, cols: usize) {
        for r in 0..rows {
            let at = r * stride;
            for (g, &y) in d[at..at + cols].iter_mut().zip(&h[at..at + cols]) {
                *g *= 1.0 - y * y;
            }
        }
    }
}

simd_fn! {
    /// Column sums of a row-major `rows x cols` matrix into `out` (`cols`).
    pub fn column_sums(m: &[f32], out: &mut [f32]) {
        out.fill(0.0);
        for row in m.chunks_exact(out.len()) {
            for (o, &v) in out.iter_mut().zip(row) {
                *o += v;
            }
        }
    }
}

simd_fn! {
    /// Sum of squares, accumulated in 8 f32 lanes then in f64.
    pub fn sum_of_squares(x: &[f32]) -> f64 {
        let mut lanes = [0.0f32; 8];
        let mut chunks = x.chunks_exact(8);
        for c in &mut chunks {
            for (l, &v) in lanes.iter_mut().zip(c) {
                *l += v * v;
            }
        }
        let tail: f64 = chunks.remainder().iter().map(|&v| (v as f64) * (v as f64)).sum();
        lanes.iter().map(|&l| l as f64).sum::<f64>() + tail
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_within_a_few_ulps_of_tanh() {
        let mut worst = 0.0f64;
        let mut x = -12.0f32;
        while x < 12.0 {
            let want = (x as f64).tanh();
            let got = fast_tanh(x) as f64;
            worst = worst.max((got - want).abs());
            x += 1e-3;
        }
        assert!(worst < 5e-7, "max abs error {worst}");
        assert_eq!(fast_tanh(0.0), 0.0);
        assert!(fast_tanh(100.0) <= 1.0 && fast_tanh(-100.0) >= -1.0);
    }

    #[test]
    fn column_sums_and_squares() {
        let m = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut out = [0.0; 3];
        column_sums(&m, &mut out);
        assert_eq!(out, [5.0, 7.0, 9.0]);
        let x: Vec<f32> = (0..21).map(|i| i as f32).collect();
        assert_eq!(
            sum_of_squares(&x),
            (0..21).map(|i| (i * i) as f64).sum::<f64>()
        );
    }
}
