//! The engine's matrix product, `C += A B` in f32, by one of three [`Kernel`]s: AVX-512 where the
//! CPU has it, AVX2 with FMA and F16C where it has those (most laptops, desktops and robot
//! computers), and the `gemm` crate anywhere (aarch64 NEON included).
//!
//! Measured here (AMD EPYC, AVX-512), the `gemm` crate reaches about 41 GFLOP/s on one core
//! whatever the shape, under half of what PyTorch's oneDNN gets from the same core; the network
//! time is ~85 % matrix products. This kernel is the textbook one (Goto/BLIS): both operands
//! packed into panels per 256-deep slice of the inner dimension, a 6 x 64 tile of C held in 24
//! AVX-512 registers (6 x 16 in 12 AVX2 registers) while the slice streams through, column panels
//! shared out over the helper threads of [`team`](crate::team). A product whose output is narrow
//! (a batch-1 window deep in the network has 7 columns) is computed transposed, so the wide
//! vector side runs along the long dimension. Such a product does a few multiply-adds per weight it reads, so memory bounds it:
//! its weight panels are kept in f16 (converted to f32 in registers; the weights files store f16
//! anyway) to halve the traffic. The wide layout holds the same f16 values widened, so a product's
//! result does not depend on which way it ran.
//!
//! Where the CPU has AVX512_BF16, [`Precision::Auto`] multiplies in bfloat16 with f32 sums
//! (`vdpbf16ps`: two multiply-adds per lane per instruction, on the same pipes and at the same
//! rate as the f32 FMA, measured here 116 against 54 GFLOP/s on one core): weights and
//! activations are rounded to bf16 (8 significant bits) as they are packed, the sums stay f32.
//! [`Precision::Bf16`] gives the same products on any CPU: where the hardware lacks them they
//! are emulated, both operands rounded to bf16 the same way and summed by the f32 kernels, so an
//! AVX2 machine checks what a BF16 one publishes.

/// Rows of C per tile (broadcast operands).
const MR: usize = 6;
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
    kernel: Kernel,
    layout: Layout,
    /// Emulated bf16: the layout holds the weights rounded to bf16, and each product's right
    /// operand (the activations) is rounded as it goes in.
    rounds_right: bool,
}

/// The matrix kernel that runs the products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// 6 x 64 tiles in AVX-512 registers; bf16 products where the CPU has AVX512_BF16.
    Avx512,
    /// 6 x 16 tiles in AVX2 registers with FMA; the f16 weight panels widened by F16C.
    Avx2,
    /// The `gemm` crate: any CPU.
    Portable,
}

/// The environment variable that forces a kernel (`auto`, `avx512`, `avx2` or `portable`), as
/// the command line's `--kernel` does.
pub const KERNEL_VARIABLE: &str = "INERTIAL_ODOMETRY_KERNEL";

impl Kernel {
    pub const ALL: [Kernel; 3] = [Kernel::Avx512, Kernel::Avx2, Kernel::Portable];

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Avx512 => "avx512",
            Kernel::Avx2 => "avx2",
            Kernel::Portable => "portable",
        }
    }

    /// Whether this CPU has the kernel's instructions.
    pub fn available(self) -> bool {
        match self {
            Kernel::Avx512 => avx512(),
            Kernel::Avx2 => avx2(),
            Kernel::Portable => true,
        }
    }

    /// The fastest kernel this CPU runs, as measured: AVX-512 where the CPU has it, else the
    /// `gemm` crate. The AVX2 kernel is level with `gemm`'s own AVX2 kernel on whole replays and
    /// behind it on wide products (54-74 against 74-86 GFLOP/s on a Zen 3 core), so it is not
    /// the default yet (`docs/performance.md`).
    pub fn best() -> Kernel {
        if avx512() {
            Kernel::Avx512
        } else {
            Kernel::Portable
        }
    }

    /// Whether `Precision::Auto` multiplies in bf16 on this kernel here.
    pub fn bf16(self) -> bool {
        Precision::Auto.bf16(self)
    }

    /// `auto` (the fastest here) or a kernel by name; one this CPU lacks is an error.
    pub fn choose(name: &str) -> Result<Kernel, String> {
        if name == "auto" {
            return Ok(Kernel::best());
        }
        let kernel = Kernel::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| format!("unknown kernel {name:?} (auto, avx512, avx2 or portable)"))?;
        if !kernel.available() {
            return Err(format!("kernel {name}: this CPU lacks its instructions"));
        }
        Ok(kernel)
    }

    /// Columns of C per register tile (the portable kernel has none of its own).
    fn nr(self) -> usize {
        #[cfg(target_arch = "x86_64")]
        {
            use x86::Tile;
            match self {
                Kernel::Avx512 => x86::Avx512::NR,
                Kernel::Avx2 => x86::Avx2::NR,
                Kernel::Portable => 0,
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        0
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the products of an engine run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    pub kernel: Kernel,
    pub precision: Precision,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            kernel: Kernel::best(),
            precision: Precision::default(),
        }
    }
}

/// What the products of packed weights multiply in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// bf16 products where the CPU has AVX512_BF16 and the AVX-512 kernel runs, else f32.
    #[default]
    Auto,
    /// bf16 products on every kernel: in hardware where `Auto` has them, else emulated (both
    /// operands rounded to bf16 as the hardware kernel rounds them, f32 sums; slower than f32).
    Bf16,
    /// f32 products (of weights held in f16 by the AVX kernels).
    F32,
}

impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Precision::Auto),
            "bf16" => Ok(Precision::Bf16),
            "f32" => Ok(Precision::F32),
            _ => Err(format!("unknown precision {s:?} (auto, bf16 or f32)")),
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::Auto => "auto",
            Precision::Bf16 => "bf16",
            Precision::F32 => "f32",
        })
    }
}

impl Precision {
    /// Whether products by `kernel` run in bf16 on the hardware here.
    fn bf16(self, kernel: Kernel) -> bool {
        self != Precision::F32 && kernel == Kernel::Avx512 && avx512_bf16()
    }

    /// Whether products by `kernel` emulate bf16 here (the hardware lacks it).
    pub fn emulates_bf16(self, kernel: Kernel) -> bool {
        self == Precision::Bf16 && !self.bf16(kernel)
    }
}

#[derive(Debug, Clone)]
enum Layout {
    /// bf16 pairs along the depth (`low | high << 16` = steps `2q`, `2q + 1`), in the same two
    /// arrangements as `Kernel`.
    Bf16 { panels: Vec<u32>, tiles: Vec<u32> },
    Tiled {
        /// For the transposed product: panel `p`, step `kk`, lane `j` is `a[p * NR + j][kk]`,
        /// f16, with the kernel's NR.
        panels: Vec<u16>,
        /// For the product as it stands: tile `t`, step `kk`, row `r` is `a[t * MR + r][kk]`.
        tiles: Vec<f32>,
    },
    /// As given, for the `gemm` crate.
    RowMajor(Vec<f32>),
}

impl Packed {
    /// `a` is `rows x depth`, row-major, packed for `options.kernel`, which this CPU must have.
    pub fn new(a: &[f32], rows: usize, depth: usize, options: Options) -> Packed {
        assert_eq!(a.len(), rows * depth);
        let kernel = options.kernel;
        assert!(kernel.available(), "kernel {kernel} on a CPU without it");
        let rounds_right = options.precision.emulates_bf16(kernel);
        let rounded: Vec<f32>;
        let a = if rounds_right {
            // f16 panels hold these exactly where f16 held the weights (every weights file's).
            rounded = rounded_to_bf16(a);
            &rounded
        } else {
            a
        };
        let layout = if kernel == Kernel::Portable {
            Layout::RowMajor(a.to_vec())
        } else if options.precision.bf16(kernel) {
            let (pairs, nr) = (depth.div_ceil(2), kernel.nr());
            let mut panels = vec![0; rows.div_ceil(nr) * pairs * nr];
            let mut tiles = vec![0; rows.div_ceil(MR) * pairs * MR];
            for (i, row) in a.chunks(depth).enumerate() {
                for (q, pair) in row.chunks(2).enumerate() {
                    let v = bf16_pair(pair[0], pair.get(1).copied().unwrap_or(0.0));
                    panels[(i / nr * pairs + q) * nr + i % nr] = v;
                    tiles[(i / MR * pairs + q) * MR + i % MR] = v;
                }
            }
            Layout::Bf16 { panels, tiles }
        } else {
            let nr = kernel.nr();
            let mut panels = vec![0; rows.div_ceil(nr) * depth * nr];
            let mut tiles = vec![0.0; rows.div_ceil(MR) * depth * MR];
            // Both layouts hold the same f16 values, so a window's velocity does not depend on
            // the batch it ran in (a crowd's pooled windows equal each stream's alone).
            for (i, row) in a.chunks_exact(depth).enumerate() {
                for (kk, v) in row.iter().enumerate() {
                    let v = half::f16::from_f32(*v);
                    panels[(i / nr * depth + kk) * nr + i % nr] = v.to_bits();
                    tiles[(i / MR * depth + kk) * MR + i % MR] = v.to_f32();
                }
            }
            Layout::Tiled { panels, tiles }
        };
        Packed {
            rows,
            depth,
            kernel,
            layout,
            rounds_right,
        }
    }

    /// The kernel the weights were packed for.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }
}

/// Whether the AVX-512 kernel can run here.
fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// Whether the AVX2 kernel can run here (FMA for its products, F16C for its f16 panels).
fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma")
        && std::arch::is_x86_feature_detected!("f16c");
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// Whether the bf16 kernel runs here (it also shuffles 16-bit lanes: AVX512BW).
fn avx512_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    return avx512()
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512bf16");
    #[cfg(not(target_arch = "x86_64"))]
    return false;
}

/// Rounded to nearest even as `vcvtne2ps2bf16` does (which also flushes subnormals, under
/// 1.2e-38, to zero: no weight or activation is that small).
fn bf16(v: f32) -> half::bf16 {
    half::bf16::from_f32(v)
}

/// Every value rounded to bf16 and back, as emulated bf16 multiplies it.
fn rounded_to_bf16(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| bf16(v).to_f32()).collect()
}

/// Two values as the kernel's bf16 pair.
fn bf16_pair(low: f32, high: f32) -> u32 {
    let b = |v: f32| u32::from(bf16(v).to_bits());
    b(low) | b(high) << 16
}

/// The left operand of a product.
#[derive(Clone, Copy)]
pub enum Left<'a> {
    /// Row-major `m x k`.
    Plain(&'a [f32]),
    Packed(&'a Packed),
}

/// `dst[m][n] += a[m][k] * b[k][n]`, all row-major and dense, by `kernel` (packed weights must
/// have been packed for it). `threads`: share the product out over the
/// [`Team`](crate::team::Team)'s threads.
#[allow(clippy::too_many_arguments)]
pub fn matmul_acc(
    dst: &mut [f32],
    a: Left<'_>,
    b: &[f32],
    m: usize,
    k: usize,
    n: usize,
    kernel: Kernel,
    threads: bool,
) {
    assert!(dst.len() == m * n && b.len() == k * n);
    assert!(kernel.available(), "kernel {kernel} on a CPU without it");
    // Emulated bf16 rounds the activations per product (a copy: this path checks, it is not fast).
    let rounded: Vec<f32>;
    let b = match a {
        Left::Packed(p) if p.rounds_right => {
            rounded = rounded_to_bf16(b);
            &rounded
        }
        _ => b,
    };
    let (plain, weights) = match a {
        Left::Plain(a) => (Some(a), Weights::Given),
        Left::Packed(p) => {
            assert!(p.rows == m && p.depth == k && p.kernel == kernel);
            match &p.layout {
                Layout::Tiled { panels, tiles } => (None, Weights::F32 { panels, tiles }),
                Layout::Bf16 { panels, tiles } => (None, Weights::Bf16 { panels, tiles }),
                Layout::RowMajor(a) => (Some(a.as_slice()), Weights::Given),
            }
        }
    };
    assert!(plain.is_none_or(|a| a.len() == m * k));
    #[cfg(target_arch = "x86_64")]
    if kernel != Kernel::Portable {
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
        // SAFETY: the CPU has the kernel's instructions (asserted above), and AVX512_BF16
        // where the weights are in bf16 (they are packed so only then); the views cover exactly
        // the slices, whose lengths were checked (A is read through its packed layouts when it
        // has them), and dst does not alias a or b.
        unsafe { x86::product(kernel, c, a, b, m, k, n, weights, threads) };
        return;
    }
    let Some(a) = plain else {
        unreachable!("weights are packed in tiles only for the x86 kernels")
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

/// The left operand's packed layouts, if it has them.
#[derive(Clone, Copy)]
enum Weights<'a> {
    /// None: A is read through its view.
    Given,
    F32 {
        panels: &'a [u16],
        tiles: &'a [f32],
    },
    Bf16 {
        panels: &'a [u32],
        tiles: &'a [u32],
    },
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
/// (`m` rows in MR tiles, `n` columns in tiles `nr` wide).
fn tile_use(m: usize, n: usize, nr: usize) -> f64 {
    let pad = |x: usize, t: usize| x as f64 / (x.div_ceil(t) * t) as f64;
    pad(m, MR) * pad(n, nr)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{KC, Kernel, MR, Strided, Weights, tile_use};
    use crate::team::Team;

    pub(super) use avx2::Avx2;
    pub(super) use avx512::Avx512;

    /// A kernel's register tile.
    pub(super) trait Tile {
        /// Columns of C per tile.
        const NR: usize;

        /// One MR x NR tile: `C[..mr][..nr] += sum over kc of a-column x b-row`; `b` holds f16
        /// values when `HALF`, f32 otherwise.
        ///
        /// # Safety
        /// The CPU has the kernel's instructions; the packed panels hold kc steps of NR (b) and
        /// MR (a) values; the tile's mr x nr corner at `c` lies inside the matrix `view` is of.
        #[allow(clippy::too_many_arguments)]
        unsafe fn tile<const HALF: bool>(
            kc: usize,
            a: *const f32,
            b: *const u8,
            c: *mut f32,
            view: Strided,
            mr: usize,
            nr: usize,
        );
    }

    /// `C += A B` with `A` m x k, `B` k x n, `C` m x n, any strides, by `kernel` (AVX-512 or
    /// AVX2); `weights` is A's packed layouts, when it has them.
    ///
    /// # Safety
    /// The CPU has the kernel's instructions, and AVX512_BF16 and AVX512BW for bf16 weights;
    /// the views cover valid matrices of those shapes (A's only where `weights` is `Given`); C
    /// aliases neither.
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn product(
        kernel: Kernel,
        c: Strided,
        a: Strided,
        b: Strided,
        m: usize,
        k: usize,
        n: usize,
        weights: Weights<'_>,
        threads: bool,
    ) {
        if m == 0 || n == 0 || k == 0 {
            return;
        }
        let nr = kernel.nr();
        // C^T = B^T A^T when that fills the wide tiles better; A^T is then the right operand,
        // already in panels where it is packed.
        let transposed = tile_use(n, m, nr) > tile_use(m, n, nr);
        let (c, a, b, m, n) = if transposed {
            (c.transposed(), b.transposed(), a.transposed(), n, m)
        } else {
            (c, a, b, m, n)
        };
        let panels = n.div_ceil(nr);
        // Few flops: threads cost more than they save (2^18 multiply-adds: ~7 µs on one core;
        // measured best of 2^15..2^23 for batch 1 on two threads), so smaller products do not
        // even fetch the team (which would start its helper threads).
        let team = (threads && m * n * k >= 1 << 18).then(Team::global);
        let threads = team.map_or(1, |team| team.threads().min(panels));
        let per = panels.div_ceil(threads);
        let work = |t: usize| {
            let range = t * per..((t + 1) * per).min(panels);
            let (tiles_a, panels_b) = match (weights, transposed) {
                (Weights::F32 { tiles, .. }, false) => (Some(tiles), None),
                (Weights::F32 { panels, .. }, true) => (None, Some(panels)),
                _ => (None, None),
            };
            // SAFETY: as for `product`; each thread writes only the columns of its own panels.
            unsafe {
                match (weights, transposed, kernel) {
                    (Weights::Bf16 { tiles, .. }, false, _) => {
                        avx512::columns_bf16(c, a, Ok(tiles), b, m, k, n, range)
                    }
                    (Weights::Bf16 { panels, .. }, true, _) => {
                        avx512::columns_bf16(c, a, Err(panels), b, m, k, n, range)
                    }
                    (_, _, Kernel::Avx512) => {
                        avx512::columns(c, a, tiles_a, b, panels_b, m, k, n, range)
                    }
                    (_, _, _) => avx2::columns(c, a, tiles_a, b, panels_b, m, k, n, range),
                }
            }
        };
        match team {
            Some(team) => team.run(threads, &work),
            None => work(0),
        }
    }

    /// The product restricted to the column panels `panels` of C, in `T`'s tiles. Inlined into
    /// each kernel's `columns`, so it is compiled with that kernel's instructions.
    ///
    /// # Safety
    /// As for [`product`], with `T` the kernel.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn columns<T: Tile>(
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
        SCRATCH.with_borrow_mut(|(packed_a, packed_b)| {
            // Only the operands that are not packed already are packed here; each pack writes
            // every value the tiles read, padding included.
            if tiles_a.is_none() {
                packed_a.resize(row_tiles * MR * KC, 0.0);
            }
            if panels_b.is_none() {
                packed_b.resize(panels.len() * KC * T::NR, 0.0);
            }
            // SAFETY: the caller's promise.
            unsafe {
                slices::<T>(
                    c, a, tiles_a, b, panels_b, m, k, n, panels, packed_a, packed_b,
                )
            }
        });
    }

    thread_local! {
        /// Each thread's packing buffers, kept between products: a fresh megabyte per product
        /// cost page faults every call.
        static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
            const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    }

    /// [`columns`]' loop over the slices of the depth, with its packing buffers.
    ///
    /// # Safety
    /// As for [`product`], with `T` the kernel.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn slices<T: Tile>(
        c: Strided,
        a: Strided,
        tiles_a: Option<&[f32]>,
        b: Strided,
        panels_b: Option<&[u16]>,
        m: usize,
        k: usize,
        n: usize,
        panels: std::ops::Range<usize>,
        packed_a: &mut [f32],
        packed_b: &mut [f32],
    ) {
        let row_tiles = m.div_ceil(MR);
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            // Tile t of this slice: at t * tile_stride + slice_offset.
            let (a_tiles, tile_stride, slice_offset) = match tiles_a {
                Some(all) => (all, k * MR, k0 * MR),
                None => {
                    // SAFETY: rows < m and columns k0..k0 + kc < k lie inside A.
                    unsafe { pack_a(packed_a, a, m, k0, kc) };
                    (&*packed_a, KC * MR, 0)
                }
            };
            // B's panels of this slice, packed once (unless packed already) ...
            let width = T::NR;
            if panels_b.is_none() {
                for (q, p) in panels.clone().enumerate() {
                    let j0 = p * width;
                    let panel = &mut packed_b[q * KC * width..(q + 1) * KC * width];
                    // SAFETY: rows k0..k0 + kc and columns j0..j0 + nr lie inside B.
                    unsafe { pack_b(panel, width, b, k0, kc, j0, width.min(n - j0)) };
                }
            }
            // ... then A in blocks of row tiles small enough to stay in L2 while every panel
            // passes over them (the panel itself stays in L1), not all of A from L3 per panel.
            for block in (0..row_tiles).step_by(BLOCK_TILES) {
                for (q, p) in panels.clone().enumerate() {
                    let j0 = p * width;
                    let nr = width.min(n - j0);
                    // Panel p starts at step 0; this slice at step k0.
                    let (half, panel) = match panels_b {
                        Some(all) => (true, all[(p * k + k0) * width..].as_ptr().cast::<u8>()),
                        None => (false, packed_b[q * KC * width..].as_ptr().cast::<u8>()),
                    };
                    for t in block..(block + BLOCK_TILES).min(row_tiles) {
                        let i0 = t * MR;
                        let (a, mr) = (
                            a_tiles[t * tile_stride + slice_offset..].as_ptr(),
                            MR.min(m - i0),
                        );
                        // SAFETY: the tile's mr x nr corner lies inside C; the panels hold kc
                        // slices of MR and NR values.
                        unsafe {
                            let c_tile = c.at(i0, j0);
                            if half {
                                T::tile::<true>(kc, a, panel, c_tile, c, mr, nr)
                            } else {
                                T::tile::<false>(kc, a, panel, c_tile, c, mr, nr)
                            }
                        };
                    }
                }
            }
        }
    }

    /// Row tiles of A per block: 16 x 6 rows x 256 steps of f32 is 96 KiB.
    const BLOCK_TILES: usize = 16;

    /// A's rows in MR-row tiles, each `kc` steps of MR values (zero past row m).
    ///
    /// # Safety
    /// Rows below m and columns `k0..k0 + kc` lie inside A.
    #[inline(always)]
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

    /// `kc` rows of B's columns `j0..j0 + nr`, `width` values a row (zero past column n).
    ///
    /// # Safety
    /// Rows `k0..k0 + kc` and columns `j0..j0 + nr` lie inside B.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn pack_b(
        dst: &mut [f32],
        width: usize,
        b: Strided,
        k0: usize,
        kc: usize,
        j0: usize,
        nr: usize,
    ) {
        for kk in 0..kc {
            let row = &mut dst[kk * width..(kk + 1) * width];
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

    /// Adds a tile spilled to rows of `W` values onto C's `mr x nr` corner at `c`.
    ///
    /// # Safety
    /// That corner lies inside the matrix `view` is of.
    #[inline(always)]
    unsafe fn add_spilled<const W: usize>(
        spill: &[[f32; W]; MR],
        c: *mut f32,
        view: Strided,
        mr: usize,
        nr: usize,
    ) {
        for (r, row) in spill.iter().enumerate().take(mr) {
            for (j, v) in row.iter().enumerate().take(nr) {
                // SAFETY: (r, j) inside the tile's valid corner, inside C.
                unsafe { *c.add(r * view.rs + j * view.cs) += v };
            }
        }
    }

    /// A kernel's entry point: [`columns`] in its tiles, compiled with its instructions.
    macro_rules! kernel_columns {
        ($tile:ty, $features:literal) => {
            /// [`super::columns`] in this kernel's tiles.
            ///
            /// # Safety
            /// As for [`super::product`], on a CPU with this kernel's instructions.
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(in super::super) unsafe fn columns(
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
                // SAFETY: the caller's promise, with this kernel.
                unsafe { super::columns::<$tile>(c, a, tiles_a, b, panels_b, m, k, n, panels) }
            }
        };
    }

    mod avx512 {
        use std::arch::x86_64::*;

        use super::super::{KC, MR, Strided};
        use super::{Tile, add_spilled};

        /// Columns of C per tile: four 16-lane registers.
        const NR: usize = 64;

        pub(in super::super) struct Avx512;

        kernel_columns!(Avx512, "avx512f");

        /// The register tile the f32 and bf16 kernels share: `$steps` steps, each loading B's
        /// four vectors (`$lanes(step, v)`) and updating every row's four accumulators with its A
        /// operand (`$broadcast(step, r)`) through `$madd(acc, a, b)`. 24 named accumulators: as
        /// an array, LLVM spilled part of it to the stack every step.
        macro_rules! tile_steps {
            ($steps:expr, $lanes:expr, $broadcast:expr, $madd:expr) => {{
                let (lanes, broadcast, madd) = ($lanes, $broadcast, $madd);
                let z = _mm512_setzero_ps();
                let (mut c00, mut c01, mut c02, mut c03) = (z, z, z, z);
                let (mut c10, mut c11, mut c12, mut c13) = (z, z, z, z);
                let (mut c20, mut c21, mut c22, mut c23) = (z, z, z, z);
                let (mut c30, mut c31, mut c32, mut c33) = (z, z, z, z);
                let (mut c40, mut c41, mut c42, mut c43) = (z, z, z, z);
                let (mut c50, mut c51, mut c52, mut c53) = (z, z, z, z);
                for s in 0..$steps {
                    let (b0, b1, b2, b3) = (lanes(s, 0), lanes(s, 1), lanes(s, 2), lanes(s, 3));
                    // One row of the tile: A's operand for row r against B's four vectors.
                    let row = |r: usize, c: (__m512, __m512, __m512, __m512)| {
                        let a = broadcast(s, r);
                        (
                            madd(c.0, a, b0),
                            madd(c.1, a, b1),
                            madd(c.2, a, b2),
                            madd(c.3, a, b3),
                        )
                    };
                    (c00, c01, c02, c03) = row(0, (c00, c01, c02, c03));
                    (c10, c11, c12, c13) = row(1, (c10, c11, c12, c13));
                    (c20, c21, c22, c23) = row(2, (c20, c21, c22, c23));
                    (c30, c31, c32, c33) = row(3, (c30, c31, c32, c33));
                    (c40, c41, c42, c43) = row(4, (c40, c41, c42, c43));
                    (c50, c51, c52, c53) = row(5, (c50, c51, c52, c53));
                }
                [
                    [c00, c01, c02, c03],
                    [c10, c11, c12, c13],
                    [c20, c21, c22, c23],
                    [c30, c31, c32, c33],
                    [c40, c41, c42, c43],
                    [c50, c51, c52, c53],
                ]
            }};
        }

        impl Tile for Avx512 {
            const NR: usize = NR;

            /// One MR x NR tile (see [`Tile::tile`]).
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
                // SAFETY: the packed panels hold kc steps of NR (b) and MR (a) values.
                let acc = tile_steps!(
                    kc,
                    |kk: usize, v: usize| unsafe {
                        if HALF {
                            let row = b.cast::<u16>().add(kk * NR + v * 16);
                            _mm512_cvtph_ps(_mm256_loadu_si256(row.cast()))
                        } else {
                            _mm512_loadu_ps(b.cast::<f32>().add(kk * NR + v * 16))
                        }
                    },
                    |kk: usize, r: usize| unsafe { _mm512_set1_ps(*a.add(kk * MR + r)) },
                    |acc, a, b| _mm512_fmadd_ps(a, b, acc)
                );
                // SAFETY: the tile's mr x nr corner lies inside C.
                unsafe { store(acc, c, view, mr, nr) };
            }
        }

        /// [`columns`] in bf16: the packed weights are A's tiles (`Ok`) or B's panels (`Err`); the
        /// other operand is packed here, slice by slice.
        #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
        #[allow(clippy::too_many_arguments)]
        pub(in super::super) unsafe fn columns_bf16(
            c: Strided,
            a: Strided,
            weights: Result<&[u32], &[u32]>,
            b: Strided,
            m: usize,
            k: usize,
            n: usize,
            panels: std::ops::Range<usize>,
        ) {
            let (row_tiles, pairs) = (m.div_ceil(MR), k.div_ceil(2));
            let mut packed = match weights {
                Ok(_) => vec![0u32; KC / 2 * NR],
                Err(_) => vec![0u32; row_tiles * MR * KC / 2],
            };
            let mut row = vec![0u32; if weights.is_err() { row_tiles * MR } else { 0 }];
            for k0 in (0..k).step_by(KC) {
                let (kc, q0) = (KC.min(k - k0), k0 / 2);
                let kp = kc.div_ceil(2);
                if weights.is_err() {
                    // SAFETY: rows < m and columns k0..k0 + kc < k lie inside A.
                    unsafe { pack_a_bf16(&mut packed, &mut row, a, m, k0, kc) };
                }
                for p in panels.clone() {
                    let (j0, nr) = (p * NR, NR.min(n - p * NR));
                    if weights.is_ok() {
                        // SAFETY: rows k0..k0 + kc and columns j0..j0 + nr lie inside B.
                        unsafe { pack_b_bf16(&mut packed, b, k0, kc, j0, nr) };
                    }
                    for t in 0..row_tiles {
                        // Tile t (panel p) of the whole depth starts at pair 0; this slice at q0.
                        let (a_pairs, b_pairs) = match weights {
                            Ok(tiles) => (&tiles[(t * pairs + q0) * MR..], &packed[..]),
                            Err(all) => (&packed[t * MR * KC / 2..], &all[(p * pairs + q0) * NR..]),
                        };
                        assert!(a_pairs.len() >= kp * MR && b_pairs.len() >= kp * NR);
                        let (i0, mr) = (t * MR, MR.min(m - t * MR));
                        // SAFETY: the tile's mr x nr corner lies inside C; both operands hold kp
                        // pairs of MR and NR values (asserted).
                        unsafe {
                            tile_bf16(
                                kp,
                                a_pairs.as_ptr(),
                                b_pairs.as_ptr(),
                                c.at(i0, j0),
                                c,
                                mr,
                                nr,
                            )
                        };
                    }
                }
            }
        }

        /// [`pack_a`] as bf16 pairs: tile t, pair q, row r at `(t * KC / 2 + q) * MR + r`. A is
        /// a transposed activation matrix (its columns contiguous); `row` has room for every tile.
        #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
        unsafe fn pack_a_bf16(
            dst: &mut [u32],
            row: &mut [u32],
            a: Strided,
            m: usize,
            k0: usize,
            kc: usize,
        ) {
            assert!(a.rs == 1 && row.len() == m.div_ceil(MR) * MR);
            for q in 0..kc.div_ceil(2) {
                // SAFETY: columns k0 + 2q (and k0 + 2q + 1 inside the slice) hold m contiguous
                // values inside A.
                unsafe {
                    let hi = (2 * q + 1 < kc).then(|| a.at(0, k0 + 2 * q + 1).cast_const());
                    interleave(&mut row[..m], a.at(0, k0 + 2 * q), hi);
                }
                for (t, values) in row.chunks_exact(MR).enumerate() {
                    let at = t * MR * KC / 2 + q * MR;
                    dst[at..at + MR].copy_from_slice(values);
                }
            }
        }

        /// [`pack_b`] as bf16 pairs: pair q, column j at `q * NR + j`. B's rows are contiguous.
        #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
        unsafe fn pack_b_bf16(
            dst: &mut [u32],
            b: Strided,
            k0: usize,
            kc: usize,
            j0: usize,
            nr: usize,
        ) {
            assert_eq!(b.cs, 1);
            for q in 0..kc.div_ceil(2) {
                let row = &mut dst[q * NR..(q + 1) * NR];
                // SAFETY: rows k0 + 2q (and k0 + 2q + 1 inside the slice) hold columns j0..j0 + nr
                // contiguously inside B.
                unsafe {
                    let hi = (2 * q + 1 < kc).then(|| b.at(k0 + 2 * q + 1, j0).cast_const());
                    interleave(&mut row[..nr], b.at(k0 + 2 * q, j0), hi);
                }
                row[nr..].fill(0);
            }
        }

        /// `dst[j] = lo[j] | hi[j] << 16` in bf16 (`hi` absent: zero), 16 at a time.
        ///
        /// # Safety
        /// `lo` and `hi` point at `dst.len()` readable values.
        #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
        unsafe fn interleave(dst: &mut [u32], lo: *const f32, hi: Option<*const f32>) {
            // Lane 2j of the result takes the low row's j, lane 2j + 1 the high row's.
            let order: [i16; 32] = std::array::from_fn(|l| (l / 2 + l % 2 * 16) as i16);
            // SAFETY: 32 i16 are one 512-bit vector.
            let order = unsafe { _mm512_loadu_si512(order.as_ptr().cast()) };
            for v in (0..dst.len()).step_by(16) {
                let mask = (u32::MAX >> (32 - 16.min(dst.len() - v))) as __mmask16;
                // SAFETY: the masked lanes lie inside `dst` and the rows (the caller's promise);
                // a pair of 16 bf16 vectors is 512 bits, as __m512i.
                unsafe {
                    let l = _mm512_maskz_loadu_ps(mask, lo.add(v));
                    let h = hi.map_or(_mm512_setzero_ps(), |h| {
                        _mm512_maskz_loadu_ps(mask, h.add(v))
                    });
                    let both: __m512i = std::mem::transmute(_mm512_cvtne2ps_pbh(h, l));
                    let pairs = _mm512_permutexvar_epi16(order, both);
                    _mm512_mask_storeu_epi32(dst[v..].as_mut_ptr().cast(), mask, pairs);
                }
            }
        }

        /// [`tile`] in bf16: `kp` pairs of MR (a) and NR (b) bf16 pairs.
        #[target_feature(enable = "avx512f,avx512bf16")]
        unsafe fn tile_bf16(
            kp: usize,
            a: *const u32,
            b: *const u32,
            c: *mut f32,
            view: Strided,
            mr: usize,
            nr: usize,
        ) {
            // SAFETY: the packed operands hold kp pairs of NR (b) and MR (a) values; a u32 pair of
            // bf16 and a 512-bit vector of them are the same bits as __m512bh.
            let acc = tile_steps!(
                kp,
                |q: usize, v: usize| -> __m512bh {
                    unsafe {
                        std::mem::transmute(_mm512_loadu_si512(b.add(q * NR + v * 16).cast()))
                    }
                },
                |q: usize, r: usize| -> __m512bh {
                    unsafe { std::mem::transmute(_mm512_set1_epi32(*a.add(q * MR + r) as i32)) }
                },
                |acc, a, b| _mm512_dpbf16_ps(acc, a, b)
            );
            // SAFETY: the tile's mr x nr corner lies inside C.
            unsafe { store(acc, c, view, mr, nr) };
        }

        /// Adds a tile's accumulators onto C's `mr x nr` corner at `c`.
        ///
        /// # Safety
        /// That corner lies inside the matrix `view` is of.
        #[target_feature(enable = "avx512f")]
        unsafe fn store(acc: [[__m512; 4]; MR], c: *mut f32, view: Strided, mr: usize, nr: usize) {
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
                // SAFETY: the caller's promise.
                unsafe { add_spilled(&spill, c, view, mr, nr) };
            }
        }
    }

    mod avx2 {
        use std::arch::x86_64::*;

        use super::super::{MR, Strided};
        use super::{Tile, add_spilled};

        /// Columns of C per tile: two 8-lane registers. With MR = 6 that is 12 accumulators, two
        /// B vectors and one broadcast: 15 of the 16 registers.
        const NR: usize = 16;

        pub(in super::super) struct Avx2;

        kernel_columns!(Avx2, "avx2,fma,f16c");

        impl Tile for Avx2 {
            const NR: usize = NR;

            /// One MR x NR tile (see [`Tile::tile`]): 12 named accumulators, as in the AVX-512
            /// kernel (an array of them was spilled to the stack).
            #[target_feature(enable = "avx2,fma,f16c")]
            unsafe fn tile<const HALF: bool>(
                kc: usize,
                a: *const f32,
                b: *const u8,
                c: *mut f32,
                view: Strided,
                mr: usize,
                nr: usize,
            ) {
                let z = _mm256_setzero_ps();
                let (mut c00, mut c01, mut c10, mut c11, mut c20, mut c21) = (z, z, z, z, z, z);
                let (mut c30, mut c31, mut c40, mut c41, mut c50, mut c51) = (z, z, z, z, z, z);
                for kk in 0..kc {
                    // SAFETY: the packed panels hold kc steps of NR (b) and MR (a) values.
                    let (b0, b1, a) = unsafe {
                        let (b0, b1) = if HALF {
                            let row = b.cast::<u16>().add(kk * NR);
                            (
                                _mm256_cvtph_ps(_mm_loadu_si128(row.cast())),
                                _mm256_cvtph_ps(_mm_loadu_si128(row.add(8).cast())),
                            )
                        } else {
                            let row = b.cast::<f32>().add(kk * NR);
                            (_mm256_loadu_ps(row), _mm256_loadu_ps(row.add(8)))
                        };
                        (b0, b1, a.add(kk * MR))
                    };
                    // One row of the tile: A's value for row r against B's two vectors.
                    let row = |r: usize, c: (__m256, __m256)| {
                        // SAFETY: r < MR values of this step.
                        let a = _mm256_set1_ps(unsafe { *a.add(r) });
                        (_mm256_fmadd_ps(a, b0, c.0), _mm256_fmadd_ps(a, b1, c.1))
                    };
                    (c00, c01) = row(0, (c00, c01));
                    (c10, c11) = row(1, (c10, c11));
                    (c20, c21) = row(2, (c20, c21));
                    (c30, c31) = row(3, (c30, c31));
                    (c40, c41) = row(4, (c40, c41));
                    (c50, c51) = row(5, (c50, c51));
                }
                let acc = [
                    [c00, c01],
                    [c10, c11],
                    [c20, c21],
                    [c30, c31],
                    [c40, c41],
                    [c50, c51],
                ];
                if view.cs == 1 && nr == NR {
                    for (r, acc_r) in acc.iter().enumerate().take(mr) {
                        for (q, v) in acc_r.iter().enumerate() {
                            // SAFETY: row r < mr and 16 columns of the tile lie inside C, contiguous.
                            unsafe {
                                let p = c.add(r * view.rs + q * 8);
                                _mm256_storeu_ps(p, _mm256_add_ps(_mm256_loadu_ps(p), *v));
                            }
                        }
                    }
                    return;
                }
                let mut spill = [[0.0f32; NR]; MR];
                for (row, acc_r) in spill.iter_mut().zip(&acc) {
                    for (q, v) in acc_r.iter().enumerate() {
                        // SAFETY: 8 floats fit at q * 8 in a row of NR.
                        unsafe { _mm256_storeu_ps(row[q * 8..].as_mut_ptr(), *v) };
                    }
                }
                // SAFETY: the tile's mr x nr corner lies inside C.
                unsafe { add_spilled(&spill, c, view, mr, nr) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// Every edge case of the tiling, on every kernel this CPU has: shapes below, at and above
    /// the tile sizes and the slice depth, narrow products that run transposed, shared out over
    /// the team or not, and accumulation onto what dst held.
    #[test]
    fn the_product_matches_a_plain_triple_loop() {
        let mut salt = 0;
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
            // Quarters from -2 to 2, which bf16 (and so f16) holds exactly: the narrow products
            // read the weights back from f16, the bf16 kernel rounds both operands to bf16. The
            // prime stride keeps neighbouring rows and columns unlike.
            let mut v = |len: usize| -> Vec<f32> {
                salt += 1;
                (0..len)
                    .map(|i| ((i * 7919 + salt * 104_729) % 17) as f32 / 4.0 - 2.0)
                    .collect()
            };
            let (a, b, start) = (v(m * k), v(k * n), v(m * n));
            let want = naive(&a, &b, m, k, n);
            for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
                let packed = [Precision::F32, Precision::Auto, Precision::Bf16]
                    .map(|precision| Packed::new(&a, m, k, Options { kernel, precision }));
                let [f32, auto, bf16] = &packed;
                for given in [
                    Left::Plain(&a),
                    Left::Packed(f32),
                    Left::Packed(auto),
                    Left::Packed(bf16),
                ] {
                    for threads in [false, true] {
                        let mut c = start.clone();
                        matmul_acc(&mut c, given, &b, m, k, n, kernel, threads);
                        for i in 0..m * n {
                            let w = want[i] + start[i] as f64;
                            let tol = 1e-4 * (k as f64).sqrt() * (1.0 + w.abs());
                            assert!(
                                (c[i] as f64 - w).abs() < tol,
                                "{kernel} {m}x{k}x{n} at {i}: {} vs {w}",
                                c[i]
                            );
                        }
                    }
                }
            }
        }
    }

    /// bf16 products, in hardware or emulated, are the exact products of both operands rounded
    /// to bf16 (8 significant bits), summed in f32: within f32's summation bound of that, and
    /// off the unrounded product by far more. Both hold on every kernel, so where the hardware
    /// runs too the two agree within twice the bound: `2 k 2^-24 sum |a b|` an element.
    #[test]
    fn bf16_products_round_both_operands_and_sum_in_f32() {
        let (m, k, n) = (70, 700, 90);
        // Values with more bits than bf16 keeps, over three orders of magnitude.
        let v = |len: usize, salt: usize| -> Vec<f32> {
            (0..len)
                .map(|i| {
                    let x = ((i * 7919 + salt * 104_729) % 10_007) as f32 / 10_007.0;
                    (x - 0.5) * 10f32.powi((i % 3) as i32 - 1) + 1e-4
                })
                .collect()
        };
        let (a, b) = (v(m * k, 1), v(k * n, 2));
        let want = naive(&rounded_to_bf16(&a), &rounded_to_bf16(&b), m, k, n);
        let unrounded = naive(&a, &b, m, k, n);
        let bound: Vec<f64> = (0..m * n)
            .map(|e| {
                let (i, j) = (e / n, e % n);
                let sum: f64 = (0..k)
                    .map(|p| (a[i * k + p] * b[p * n + j]).abs() as f64)
                    .sum();
                k as f64 * 2f64.powi(-24) * sum
            })
            .collect();
        let mut results = Vec::new();
        for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
            let options = Options {
                kernel,
                precision: Precision::Bf16,
            };
            // Wide (as it stands) and narrow (transposed) products.
            for (rows, cols) in [(m, n), (m, 3)] {
                let b = &b[..];
                let b: Vec<f32> = (0..k)
                    .flat_map(|p| b[p * n..p * n + cols].to_vec())
                    .collect();
                let mut c = vec![0.0; rows * cols];
                let packed = Packed::new(&a[..rows * k], rows, k, options);
                matmul_acc(
                    &mut c,
                    Left::Packed(&packed),
                    &b,
                    rows,
                    k,
                    cols,
                    kernel,
                    true,
                );
                let (mut rounded_sq, mut unrounded_sq) = (0.0, 0.0);
                for (e, got) in c.iter().enumerate() {
                    let at = (e / cols) * n + e % cols;
                    let err = (*got as f64 - want[at]).abs();
                    assert!(
                        err <= bound[at],
                        "{kernel} {rows}x{cols} at {e}: {got} vs {}",
                        want[at]
                    );
                    rounded_sq += err * err;
                    unrounded_sq += (*got as f64 - unrounded[at]).powi(2);
                }
                // The rounding, not the sums, is what moves the result: off the unrounded
                // product by over 1000 times as much RMS (measured 3e4 on avx2 and portable).
                assert!(
                    unrounded_sq > 1e6 * rounded_sq,
                    "{kernel} {rows}x{cols}: {unrounded_sq} vs {rounded_sq}"
                );
                results.push((kernel, rows, cols, c));
            }
        }
        for (kernel, rows, cols, c) in &results {
            for (other, r2, c2, d) in &results {
                if (rows, cols) == (r2, c2) {
                    for (e, (x, y)) in c.iter().zip(d).enumerate() {
                        let at = (e / cols) * n + e % cols;
                        let diff = (*x as f64 - *y as f64).abs();
                        assert!(
                            diff <= 2.0 * bound[at],
                            "{kernel} vs {other} at {e}: {x} vs {y}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn bf16_is_a_precision_on_every_kernel() {
        assert_eq!("bf16".parse::<Precision>().unwrap(), Precision::Bf16);
        assert_eq!(Precision::Bf16.to_string(), "bf16");
        assert!(
            "f16"
                .parse::<Precision>()
                .unwrap_err()
                .contains("auto, bf16 or f32")
        );
        for kernel in Kernel::ALL {
            // Emulated exactly where the hardware products do not run; never for the others.
            assert_eq!(Precision::Bf16.emulates_bf16(kernel), !kernel.bf16());
            assert!(
                !Precision::Auto.emulates_bf16(kernel) && !Precision::F32.emulates_bf16(kernel)
            );
        }
    }

    #[test]
    fn kernels_are_chosen_by_name_and_only_where_the_cpu_has_them() {
        assert_eq!(Kernel::choose("auto").unwrap(), Kernel::best());
        assert_eq!(Kernel::choose("portable").unwrap(), Kernel::Portable);
        for kernel in Kernel::ALL {
            assert_eq!(Kernel::choose(kernel.name()).is_ok(), kernel.available());
        }
        assert!(
            Kernel::choose("neon")
                .unwrap_err()
                .contains("unknown kernel")
        );
        // Where AVX-512 runs, AVX2 does too (every AVX-512 CPU has AVX2, FMA and F16C).
        assert!(!Kernel::Avx512.available() || Kernel::Avx2.available());
    }
}
