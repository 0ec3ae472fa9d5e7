//! The network's dense products and element-wise passes on several threads,
//! with results that do not depend on the thread count.
//!
//! Each matrix product is cut into a fixed set of output blocks (at most
//! [`BLOCK`] columns, or rows where the output is taller than wide) that
//! depends only on the shapes, never on the thread count; each block is one
//! single-threaded `gemm` call, with its epilogue (bias and tanh, or the
//! tanh backward) applied by the thread that computed it. Threads only
//! decide which blocks run at the same time, so 1, 2 or N threads make the
//! same float operations in the same order: bit-identical weights.
//!
//! candle's own path hands every product to gemm's rayon split, which at
//! the network's sizes (128 x 512 x 512) costs more than it saves; here a
//! persistent pool ([`crate::pool`]) takes whole blocks.

use std::sync::{Arc, RwLock};

use crate::pool::Pool;

/// Widest output block of one product (columns, or rows of a tall output).
pub const BLOCK: usize = 64;

/// Element-wise passes (Adam, the gradient norm) work in chunks of this
/// many floats.
pub const CHUNK: usize = 1 << 15;

/// Below this many multiply-adds a product runs its blocks on the calling
/// thread: waking the pool costs more (a robot's decision is a batch of
/// one). The blocks are the same either way.
const MIN_PARALLEL_MACS: usize = 1 << 17;

/// The pool products run on (none: on the calling thread), and its size.
static POOL: RwLock<(usize, Option<Arc<Pool>>)> = RwLock::new((1, None));

/// Why the thread count cannot be set.
#[derive(Debug, thiserror::Error)]
pub enum ThreadsError {
    #[error("threads: needs 1 or more, got 0")]
    Zero,
    #[error("threads: cannot start a pool of {0}: {1}")]
    Pool(usize, String),
}

/// Sets the threads of every later product (default 1). Results do not
/// depend on it.
pub fn set_threads(n: usize) -> Result<(), ThreadsError> {
    if n == 0 {
        return Err(ThreadsError::Zero);
    }
    let pool = if n > 1 {
        Some(Arc::new(
            Pool::new(n).map_err(|e| ThreadsError::Pool(n, e.to_string()))?,
        ))
    } else {
        None
    };
    *POOL.write().unwrap_or_else(|e| e.into_inner()) = (n, pool);
    Ok(())
}

/// The threads products run on.
pub fn threads() -> usize {
    POOL.read().unwrap_or_else(|e| e.into_inner()).0
}

fn pool() -> Option<Arc<Pool>> {
    POOL.read().unwrap_or_else(|e| e.into_inner()).1.clone()
}

/// Runs `f(i)` for every `i` in `0..n`, on the pool where there is one and
/// `parallel` holds.
fn for_each(n: usize, parallel: bool, f: impl Fn(usize) + Sync) {
    match pool() {
        Some(p) if parallel && n > 1 => p.run(n, &f),
        _ => (0..n).for_each(f),
    }
}

/// A slice the pool's threads may share, each touching only its own chunk.
#[derive(Clone, Copy)]
struct Shared<T>(*mut T, usize);
// SAFETY: every user touches disjoint chunks and waits for all of them.
unsafe impl<T> Send for Shared<T> {}
unsafe impl<T> Sync for Shared<T> {}

impl<T> Shared<T> {
    fn of(s: &[T]) -> Self {
        Self(s.as_ptr() as *mut T, s.len())
    }
    /// Element `i`.
    ///
    /// # Safety
    /// As for [`Shared::chunk`].
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, i: usize) -> &mut T {
        assert!(i < self.1);
        &mut *self.0.add(i)
    }
    /// Chunk `i` of [`CHUNK`] elements.
    ///
    /// # Safety
    /// No two live chunks overlap, and the slice outlives them; only a
    /// slice given as `&mut` may be written through.
    #[allow(clippy::mut_from_ref)]
    unsafe fn chunk(&self, i: usize) -> &mut [T] {
        let lo = (i * CHUNK).min(self.1);
        let hi = ((i + 1) * CHUNK).min(self.1);
        std::slice::from_raw_parts_mut(self.0.add(lo), hi - lo)
    }
}

/// Runs `f` on each chunk of [`CHUNK`] elements of `a` and the matching
/// chunks of `b`, `c` and `d` (all of `a`'s length), on the pool.
pub fn zip4_chunks(
    a: &mut [f32],
    b: &[f32],
    c: &mut [f32],
    d: &mut [f32],
    f: impl Fn(&mut [f32], &[f32], &mut [f32], &mut [f32]) + Sync,
) {
    assert!(
        b.len() == a.len() && c.len() == a.len() && d.len() == a.len(),
        "zip4_chunks: lengths {} {} {} {}",
        a.len(),
        b.len(),
        c.len(),
        d.len()
    );
    let (sa, sb, sc, sd) = (Shared::of(a), Shared::of(b), Shared::of(c), Shared::of(d));
    // SAFETY: chunk i of each slice is touched by job i only; `b` is read.
    for_each(a.len().div_ceil(CHUNK), true, |i| unsafe {
        f(sa.chunk(i), sb.chunk(i), sc.chunk(i), sd.chunk(i))
    });
}

/// `f` of each chunk of [`CHUNK`] elements of `x`, summed in chunk order.
pub fn chunked_sum(x: &[f32], f: impl Fn(&[f32]) -> f64 + Sync) -> f64 {
    let mut parts = vec![0.0f64; x.len().div_ceil(CHUNK)];
    let (sx, sp) = (Shared::of(x), Shared(parts.as_mut_ptr(), parts.len()));
    // SAFETY: job i reads chunk i of `x` and writes part i only.
    for_each(parts.len(), true, |i| unsafe {
        *sp.get(i) = f(sx.chunk(i));
    });
    parts.iter().sum()
}

/// A row-major matrix operand: its data and its strides in elements.
#[derive(Clone, Copy)]
pub struct Operand<'a> {
    pub data: &'a [f32],
    /// Step between rows.
    pub rs: usize,
    /// Step between columns.
    pub cs: usize,
}

impl<'a> Operand<'a> {
    /// A row-major `_ x cols` matrix.
    pub fn rows(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }
    /// The transpose of a row-major `_ x cols` matrix.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }
}

/// A raw pointer the pool's threads may share: each block writes only its
/// own part of the output.
#[derive(Clone, Copy)]
struct Out(*mut f32);
// SAFETY: blocks write disjoint elements, and `matmul` waits for all of them.
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

impl Out {
    /// The output's element `offset` (a method, so that closures capture
    /// the whole `Out`, not its raw pointer).
    ///
    /// # Safety
    /// `offset` is inside the output.
    unsafe fn at(&self, offset: usize) -> *mut f32 {
        self.0.add(offset)
    }
}

/// `lhs (m x k) . rhs (k x n)` into a fresh row-major `m x n`, block by
/// block; `epilogue(block, rows, cols)` runs on each block right after it
/// is computed (`block` is its `rows x cols` part of the output, row
/// stride `n`, as a slice from its first element).
pub fn matmul(
    m: usize,
    k: usize,
    n: usize,
    lhs: Operand,
    rhs: Operand,
    epilogue: impl Fn(&mut [f32], std::ops::Range<usize>, std::ops::Range<usize>) + Sync,
) -> Vec<f32> {
    if m == 0 || n == 0 {
        return Vec::new();
    }
    assert!(
        fits(lhs, m, k) && fits(rhs, k, n),
        "matmul operands smaller than {m} x {k} x {n}"
    );
    // Split the longer side of the output; the split depends on the shapes
    // only.
    let by_cols = n >= m;
    let side = if by_cols { n } else { m };
    let blocks = side.div_ceil(BLOCK);
    // Not zeroed first (that pass cost 2 % of a training run, on one
    // thread): gemm writes every element of each block (alpha 0: dst is
    // written, never read).
    let mut out: Vec<std::mem::MaybeUninit<f32>> = Vec::with_capacity(m * n);
    // SAFETY: MaybeUninit elements need no initialisation.
    unsafe { out.set_len(m * n) };
    let dst = Out(out.as_mut_ptr().cast::<f32>());
    let job = |b: usize| {
        let (lo, hi) = (b * BLOCK, ((b + 1) * BLOCK).min(side));
        let (rows, cols) = if by_cols {
            (0..m, lo..hi)
        } else {
            (lo..hi, 0..n)
        };
        let offset = rows.start * n + cols.start;
        // SAFETY: the operands hold the product's elements (checked above);
        // `dst` is `m x n` and this block writes only its rows x cols.
        unsafe {
            gemm::gemm(
                rows.len(),
                cols.len(),
                k,
                dst.at(offset),
                1,
                n as isize,
                false,
                lhs.data.as_ptr().add(rows.start * lhs.rs),
                lhs.cs as isize,
                lhs.rs as isize,
                rhs.data.as_ptr().add(cols.start * rhs.cs),
                rhs.cs as isize,
                rhs.rs as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
            let len = (rows.len() - 1) * n + cols.len();
            let block = std::slice::from_raw_parts_mut(dst.at(offset), len);
            epilogue(block, rows, cols);
        }
    };
    for_each(blocks, m * k * n >= MIN_PARALLEL_MACS, job);
    let mut out = std::mem::ManuallyDrop::new(out);
    // SAFETY: the blocks cover the output and each wrote all of its part.
    unsafe { Vec::from_raw_parts(out.as_mut_ptr().cast::<f32>(), out.len(), out.capacity()) }
}

/// Whether a `rows x cols` matrix with `op`'s strides lies inside its data.
fn fits(op: Operand, rows: usize, cols: usize) -> bool {
    rows == 0 || cols == 0 || (rows - 1) * op.rs + (cols - 1) * op.cs < op.data.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        out
    }

    #[test]
    fn blocks_of_either_side_make_the_product() {
        // Wide (split by columns), tall (split by rows), and tiny outputs.
        for (m, k, n) in [(3, 5, 300), (300, 4, 7), (2, 3, 1), (130, 17, 129)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 13) as f32 - 6.0).collect();
            let got = matmul(
                m,
                k,
                n,
                Operand::rows(&a, k),
                Operand::rows(&b, n),
                |_, _, _| {},
            );
            assert_eq!(got, naive(m, k, n, &a, &b), "{m} x {k} x {n}");
            // b^T given as the transpose of an n x k matrix.
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let got_t = matmul(
                m,
                k,
                n,
                Operand::rows(&a, k),
                Operand::transposed(&bt, k),
                |_, _, _| {},
            );
            assert_eq!(got_t, got);
        }
    }

    #[test]
    fn the_epilogue_sees_each_output_element_once() {
        let (m, k, n) = (5, 3, 2 * BLOCK + 3);
        let a = vec![1.0f32; m * k];
        let b = vec![1.0f32; k * n];
        let out = matmul(
            m,
            k,
            n,
            Operand::rows(&a, k),
            Operand::rows(&b, n),
            |blk, rows, cols| {
                for r in 0..rows.len() {
                    for v in &mut blk[r * n..r * n + cols.len()] {
                        *v += 1.0;
                    }
                }
            },
        );
        assert!(out.iter().all(|&v| v == k as f32 + 1.0));
    }
}
