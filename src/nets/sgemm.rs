//! The engine's matrix product, `C += A B` in f32: an AVX-512 kernel where the CPU has one, the
//! `gemm` crate elsewhere.
//!
//! Measured here (AMD EPYC, AVX-512), the `gemm` crate reaches about 41 GFLOP/s on one core
//! whatever the shape, under half of what PyTorch's oneDNN gets from the same core; the network
//! time is ~85 % matrix products. This kernel is the textbook one (Goto/BLIS): both operands
//! packed into panels per 256-deep slice of the inner dimension, a 6 x 64 tile of C held in 24
//! registers while the slice streams through, tiles shared out over rayon's threads. A product
//! whose output is narrow (a batch-1 window deep in the network has 7 columns) is computed
//! transposed, so the 64-wide vector side runs along the long dimension. Such a product does a
//! few multiply-adds per weight it reads, so memory bounds it: its weight panels are kept in f16
//! (converted to f32 in registers; the weights files store f16 anyway) to halve the traffic.

/// Rows of C per tile (broadcast operands).
const MR: usize = 6;
/// Columns of C per tile: four 16-lane registers.
const NR: usize = 64;
/// Depth of one packed slice: a 256 x 64 panel of B (64 KiB) stays in L2 while every tile row
/// of A passes over it.
const KC: usize = 256;

/// A constant left operand (a layer's weights) packed once in both of the kernel's layouts:
/// re-packing the weights every call cost more than a narrow product (a batch-1 window deep in
/// the network, which runs transposed) and a few per cent of a wide one.
#[derive(Debug, Clone)]
pub struct Packed {
    rows: usize,
    depth: usize,
    layout: Layout,
}

#[derive(Debug, Clone)]
enum Layout {
    Kernel {
        /// For the transposed product: panel `p`, step `kk`, lane `j` is `a[p * NR + j][kk]`,
        /// f16.
        panels: Vec<u16>,
        /// For the product as it stands: tile `t`, step `kk`, row `r` is `a[t * MR + r][kk]`.
        tiles: Vec<f32>,
    },
    /// As given, for the `gemm` crate on CPUs without AVX-512.
    RowMajor(Vec<f32>),
}

impl Packed {
    /// `a` is `rows x depth`, row-major.
    pub fn new(a: &[f32], rows: usize, depth: usize) -> Packed {
        assert_eq!(a.len(), rows * depth);
        if !avx512() {
            return Packed {
                rows,
                depth,
                layout: Layout::RowMajor(a.to_vec()),
            };
        }
        let mut panels = vec![0; rows.div_ceil(NR) * depth * NR];
        let mut tiles = vec![0.0; rows.div_ceil(MR) * depth * MR];
        for (i, row) in a.chunks_exact(depth).enumerate() {
            for (kk, v) in row.iter().enumerate() {
                panels[(i / NR * depth + kk) * NR + i % NR] = half::f16::from_f32(*v).to_bits();
                tiles[(i / MR * depth + kk) * MR + i % MR] = *v;
            }
        }
        Packed {
            rows,
            depth,
            layout: Layout::Kernel { panels, tiles },
        }
    }
}

/// Whether the AVX-512 kernel runs here (else the `gemm` crate).
fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// The left operand of a product.
#[derive(Clone, Copy)]
pub enum Left<'a> {
    /// Row-major `m x k`.
    Plain(&'a [f32]),
    Packed(&'a Packed),
}

/// `dst[m][n] += a[m][k] * b[k][n]`, all row-major and dense. `threads`: share the product out
/// over rayon's threads.
pub fn matmul_acc(
    dst: &mut [f32],
    a: Left<'_>,
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    threads: bool,
) {
    assert!(dst.len() == m * n && b.len() == k * n);
    let (plain, kernel) = match a {
        Left::Plain(a) => (Some(a), None),
        Left::Packed(p) => {
            assert!(p.rows == m && p.depth == k);
            match &p.layout {
                Layout::Kernel { panels, tiles } => (None, Some((panels, tiles))),
                Layout::RowMajor(a) => (Some(a.as_slice()), None),
            }
        }
    };
    assert!(plain.is_none_or(|a| a.len() == m * k));
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        let c = Strided {
            ptr: dst.as_mut_ptr(),
            rs: n,
            cs: 1,
        };
        // Packed weights are read from their layouts only: the view is never dereferenced.
        let a = Strided {
            ptr: plain.map_or(std::ptr::null_mut(), |a| a.as_ptr().cast_mut()),
            rs: k,
            cs: 1,
        };
        let b = Strided {
            ptr: b.as_ptr().cast_mut(),
            rs: n,
            cs: 1,
        };
        // SAFETY: the CPU has AVX-512F (checked above); the views cover exactly the slices,
        // whose lengths were checked (A is read through its packed layouts when it has them),
        // and dst does not alias a or b.
        unsafe { avx512::product(c, a, b, m, k, n, kernel, threads) };
        return;
    }
    let Some(a) = plain else {
        unreachable!("weights are packed for AVX-512 only where the CPU has it")
    };
    // SAFETY: dense row-major m x n, m x k and k x n buffers (checked above); dst is not aliased.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            true,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            if threads {
                gemm::Parallelism::Rayon(0)
            } else {
                gemm::Parallelism::None
            },
        );
    }
}

/// A matrix by its first element and its row and column strides (in elements).
#[derive(Clone, Copy)]
struct Strided {
    ptr: *mut f32,
    rs: usize,
    cs: usize,
}

// SAFETY: the views are only shared between the threads of one product, which read the
// operands and write disjoint tiles of the output.
unsafe impl Send for Strided {}
unsafe impl Sync for Strided {}

impl Strided {
    fn transposed(self) -> Strided {
        Strided {
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    /// # Safety
    /// `(i, j)` lies inside the viewed matrix.
    unsafe fn at(&self, i: usize, j: usize) -> *mut f32 {
        // SAFETY: the caller keeps (i, j) inside the matrix.
        unsafe { self.ptr.add(i * self.rs + j * self.cs) }
    }
}

/// How much of the padded tiles holds real output, for the product computed as it stands
/// (`m` rows in MR tiles, `n` columns in NR tiles).
fn tile_use(m: usize, n: usize) -> f64 {
    let pad = |x: usize, t: usize| x as f64 / (x.div_ceil(t) * t) as f64;
    pad(m, MR) * pad(n, NR)
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use rayon::prelude::*;

    use super::{KC, MR, NR, Strided, tile_use};

    /// `C += A B` with `A` m x k, `B` k x n, `C` m x n, any strides; `packed` is A's panels
    /// (f16) and tiles, when it has them.
    ///
    /// # Safety
    /// The CPU has AVX-512F; the views cover valid matrices of those shapes (A's only where
    /// `packed` is absent); C aliases neither.
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn product(
        c: Strided,
        a: Strided,
        b: Strided,
        m: usize,
        k: usize,
        n: usize,
        packed: Option<(&Vec<u16>, &Vec<f32>)>,
        threads: bool,
    ) {
        if m == 0 || n == 0 || k == 0 {
            return;
        }
        // C^T = B^T A^T when that fills the 64-wide tiles better; A^T is then the right
        // operand, already in panels where `packed` has it.
        let (c, a, b, m, n, tiles_a, panels_b) = if tile_use(n, m) > tile_use(m, n) {
            let panels_b = packed.map(|(panels, _)| panels.as_slice());
            (
                c.transposed(),
                b.transposed(),
                a.transposed(),
                n,
                m,
                None,
                panels_b,
            )
        } else {
            (
                c,
                a,
                b,
                m,
                n,
                packed.map(|(_, tiles)| tiles.as_slice()),
                None,
            )
        };
        let panels = n.div_ceil(NR);
        // Few flops: threads cost more than they save.
        let threads = if threads && m * n * k >= 1 << 21 {
            rayon::current_num_threads().min(panels)
        } else {
            1
        };
        let per = panels.div_ceil(threads);
        let work = |t: usize| {
            let first = t * per;
            let last = ((t + 1) * per).min(panels);
            // SAFETY: as for `product`; each thread writes only the columns of its own panels.
            unsafe { columns(c, a, tiles_a, b, panels_b, m, k, n, first..last) };
        };
        if threads == 1 {
            work(0);
        } else {
            (0..threads).into_par_iter().for_each(work);
        }
    }

    /// The product restricted to the column panels `panels` of C.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn columns(
        c: Strided,
        a: Strided,
        tiles_a: Option<&[f32]>,
        b: Strided,
        panels_b: Option<&[u16]>,
        m: usize,
        k: usize,
        n: usize,
        panels: std::ops::Range<usize>,
    ) {
        let row_tiles = m.div_ceil(MR);
        let mut packed_a = vec![0.0f32; row_tiles * MR * KC];
        let mut packed_b = vec![0.0f32; KC * NR];
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            // Tile t of this slice: at t * tile_stride + slice_offset.
            let (a_tiles, tile_stride, slice_offset) = match tiles_a {
                Some(all) => (all, k * MR, k0 * MR),
                None => {
                    // SAFETY: rows < m and columns k0..k0 + kc < k lie inside A.
                    unsafe { pack_a(&mut packed_a, a, m, k0, kc) };
                    (packed_a.as_slice(), KC * MR, 0)
                }
            };
            for p in panels.clone() {
                let j0 = p * NR;
                let nr = NR.min(n - j0);
                // Panel p starts at step 0; this slice at step k0.
                let given = panels_b.map(|all| &all[(p * k + k0) * NR..(p * k + k0 + kc) * NR]);
                if given.is_none() {
                    // SAFETY: rows k0..k0 + kc and columns j0..j0 + nr lie inside B.
                    unsafe { pack_b(&mut packed_b, b, k0, kc, j0, nr) };
                }
                for t in 0..row_tiles {
                    let i0 = t * MR;
                    let (a, mr) = (
                        a_tiles[t * tile_stride + slice_offset..].as_ptr(),
                        MR.min(m - i0),
                    );
                    // SAFETY: the tile's mr x nr corner lies inside C; the panels hold kc
                    // slices of MR and NR values.
                    unsafe {
                        let c_tile = c.at(i0, j0);
                        match given {
                            Some(half) => {
                                tile::<true>(kc, a, half.as_ptr().cast(), c_tile, c, mr, nr)
                            }
                            None => {
                                tile::<false>(kc, a, packed_b.as_ptr().cast(), c_tile, c, mr, nr)
                            }
                        }
                    };
                }
            }
        }
    }

    /// A's rows in MR-row tiles, each `kc` steps of MR values (zero past row m).
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_a(dst: &mut [f32], a: Strided, m: usize, k0: usize, kc: usize) {
        for t in 0..m.div_ceil(MR) {
            let tile = &mut dst[t * MR * KC..t * MR * KC + kc * MR];
            for r in 0..MR {
                let i = t * MR + r;
                for kk in 0..kc {
                    tile[kk * MR + r] = if i < m {
                        // SAFETY: i < m and k0 + kk < k (the caller's slice).
                        unsafe { *a.at(i, k0 + kk) }
                    } else {
                        0.0
                    };
                }
            }
        }
    }

    /// `kc` rows of B's columns `j0..j0 + nr`, NR values a row (zero past column n).
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_b(dst: &mut [f32], b: Strided, k0: usize, kc: usize, j0: usize, nr: usize) {
        for kk in 0..kc {
            let row = &mut dst[kk * NR..(kk + 1) * NR];
            if b.cs == 1 {
                // SAFETY: columns j0..j0 + nr of row k0 + kk are contiguous and inside B.
                let src = unsafe { std::slice::from_raw_parts(b.at(k0 + kk, j0), nr) };
                row[..nr].copy_from_slice(src);
            } else {
                for (j, v) in row[..nr].iter_mut().enumerate() {
                    // SAFETY: inside B, as above.
                    *v = unsafe { *b.at(k0 + kk, j0 + j) };
                }
            }
            row[nr..].fill(0.0);
        }
    }

    /// One MR x NR tile: `C[..mr][..nr] += sum over kc of a-column x b-row`; `b` holds f16
    /// values when `HALF`, f32 otherwise.
    #[target_feature(enable = "avx512f")]
    unsafe fn tile<const HALF: bool>(
        kc: usize,
        a: *const f32,
        b: *const u8,
        c: *mut f32,
        view: Strided,
        mr: usize,
        nr: usize,
    ) {
        // 24 named accumulators: as an array, LLVM spilled part of it to the stack every step.
        let z = _mm512_setzero_ps();
        let (mut c00, mut c01, mut c02, mut c03) = (z, z, z, z);
        let (mut c10, mut c11, mut c12, mut c13) = (z, z, z, z);
        let (mut c20, mut c21, mut c22, mut c23) = (z, z, z, z);
        let (mut c30, mut c31, mut c32, mut c33) = (z, z, z, z);
        let (mut c40, mut c41, mut c42, mut c43) = (z, z, z, z);
        let (mut c50, mut c51, mut c52, mut c53) = (z, z, z, z);
        for kk in 0..kc {
            // SAFETY: the packed panels hold kc steps of NR (b) and MR (a) values.
            unsafe {
                macro_rules! lanes {
                    ($q:expr) => {
                        if HALF {
                            let row = b.cast::<u16>().add(kk * NR + $q * 16);
                            _mm512_cvtph_ps(_mm256_loadu_si256(row.cast()))
                        } else {
                            _mm512_loadu_ps(b.cast::<f32>().add(kk * NR + $q * 16))
                        }
                    };
                }
                let (b0, b1, b2, b3) = (lanes!(0), lanes!(1), lanes!(2), lanes!(3));
                let col = a.add(kk * MR);
                // One row of the tile: broadcast A's value, four multiply-adds.
                macro_rules! fma_row {
                    ($a:expr, $c0:ident, $c1:ident, $c2:ident, $c3:ident) => {
                        let av = _mm512_set1_ps($a);
                        $c0 = _mm512_fmadd_ps(av, b0, $c0);
                        $c1 = _mm512_fmadd_ps(av, b1, $c1);
                        $c2 = _mm512_fmadd_ps(av, b2, $c2);
                        $c3 = _mm512_fmadd_ps(av, b3, $c3);
                    };
                }
                fma_row!(*col.add(0), c00, c01, c02, c03);
                fma_row!(*col.add(1), c10, c11, c12, c13);
                fma_row!(*col.add(2), c20, c21, c22, c23);
                fma_row!(*col.add(3), c30, c31, c32, c33);
                fma_row!(*col.add(4), c40, c41, c42, c43);
                fma_row!(*col.add(5), c50, c51, c52, c53);
            }
        }
        let acc = [
            [c00, c01, c02, c03],
            [c10, c11, c12, c13],
            [c20, c21, c22, c23],
            [c30, c31, c32, c33],
            [c40, c41, c42, c43],
            [c50, c51, c52, c53],
        ];
        if view.cs == 1 && nr == NR {
            for (r, acc_r) in acc.iter().enumerate().take(mr) {
                for (q, v) in acc_r.iter().enumerate() {
                    // SAFETY: row r < mr and 64 columns of the tile lie inside C, contiguous.
                    unsafe {
                        let p = c.add(r * view.rs + q * 16);
                        _mm512_storeu_ps(p, _mm512_add_ps(_mm512_loadu_ps(p), *v));
                    }
                }
            }
        } else {
            let mut spill = [[0.0f32; NR]; MR];
            for (r, acc_r) in acc.iter().enumerate() {
                for (q, v) in acc_r.iter().enumerate() {
                    // SAFETY: 16 floats fit at q * 16 in a row of NR.
                    unsafe { _mm512_storeu_ps(spill[r][q * 16..].as_mut_ptr(), *v) };
                }
            }
            for (r, row) in spill.iter().enumerate().take(mr) {
                for (j, v) in row.iter().enumerate().take(nr) {
                    // SAFETY: (r, j) inside the tile's valid corner, inside C.
                    unsafe { *c.add(r * view.rs + j * view.cs) += v };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k)
                    .map(|p| a[i * k + p] as f64 * b[p * n + j] as f64)
                    .sum();
            }
        }
        c
    }

    /// Every edge case of the tiling: shapes below, at and above the tile sizes and the slice
    /// depth, narrow products that run transposed, and accumulation onto what dst held.
    #[test]
    fn the_product_matches_a_plain_triple_loop() {
        let mut rng = Rng::new(5, 6, 7);
        for &(m, k, n) in &[
            (1, 1, 1),
            (6, 256, 64),
            (7, 257, 65),
            (26, 78, 50),
            (2048, 300, 7),
            (13, 600, 200),
            (64, 3, 2),
            (130, 40, 1),
        ] {
            // Values f16 holds exactly: the narrow products read the weights back from f16.
            let mut v = |len: usize| -> Vec<f32> {
                (0..len)
                    .map(|_| half::f16::from_f32(rng.normal() as f32).to_f32())
                    .collect()
            };
            let (a, b, start) = (v(m * k), v(k * n), v(m * n));
            let want = naive(&a, &b, m, k, n);
            let packed = Packed::new(&a, m, k);
            for given in [Left::Plain(&a), Left::Packed(&packed)] {
                let mut c = start.clone();
                matmul_acc(&mut c, given, &b, m, k, n, true);
                for i in 0..m * n {
                    let w = want[i] + start[i] as f64;
                    let tol = 1e-4 * (k as f64).sqrt() * (1.0 + w.abs());
                    assert!(
                        (c[i] as f64 - w).abs() < tol,
                        "{m}x{k}x{n} at {i}: {} vs {w}",
                        c[i]
                    );
                }
            }
        }
    }
}
