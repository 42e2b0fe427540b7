//! A network as a velocity source: windows in, velocities out, through the inference engine.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{UnitComplex, Vector2};

use super::canonical;
pub use super::engine::Runner;
use super::engine::{Act, FastNet};
use super::inference_device;
use super::sgemm::{Kernel, Precision};
use super::weights::{self, WeightsError, WeightsInfo};
use inertial_odometry_core::resample::Window;
use inertial_odometry_core::velocity::{Method, VelocityError, VelocitySource, measured};

/// How the networks run: the parameters `inference.*`, which the command line's `--kernel`,
/// `--precision`, `--yaw-ensemble` and `--yaw-mode` override.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inference {
    /// The engine's kernel or burn (`--kernel`; the fastest this CPU has by default).
    pub kernel: Runner,
    pub precision: Precision,
    /// The yaw ensemble's size N: velocities of the input turned about the vertical in N equal
    /// steps, turned back and averaged (1: as trained), spent as `yaw_mode` says.
    ///
    /// Training's random yaw makes a network nearly, not exactly, equivariant to yaw; what is
    /// left is partly an output bias fixed in the window's frame, which integrates into a
    /// straight drift. The average over N turns is exactly equivariant to turns by 360/N
    /// degrees and cancels a fixed bias for any N >= 2. Measured on val (docs/networks.md): mean ATE
    /// 2.60 -> 1.79 m (RoNIN-ResNet) and 4.19 -> 1.81 m (paper net) at N = 4; N = 8 gained
    /// nothing more.
    pub yaw_ensemble: usize,
    pub yaw_mode: YawMode,
}

impl Default for Inference {
    fn default() -> Self {
        Inference {
            kernel: Runner::Engine(Kernel::best()),
            precision: Precision::default(),
            yaw_ensemble: 4,
            yaw_mode: YawMode::default(),
        }
    }
}

impl Inference {
    /// burn's modules multiply in f32 only: bf16 asked of them is an error, not a quiet f32.
    pub fn check(&self) -> Result<(), String> {
        if self.kernel == Runner::Burn && self.precision == Precision::Bf16 {
            return Err(
                "precision bf16 needs an engine kernel (auto, avx512, avx2 or portable): \
                        burn multiplies in f32"
                    .into(),
            );
        }
        Ok(())
    }
}

/// Where the yaw ensemble's N turns go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum YawMode {
    /// One pass a window: consecutive windows take the turns in turn, and the pipeline averages
    /// the last N windows' velocities into one estimate of their joint span. A bias fixed in the
    /// window's frame cancels as in `Each`, at a quarter of its cost for N = 4; the estimate
    /// covers (N - 1) strides more than one window and is stamped at that span's centre.
    #[default]
    Cycle,
    /// N passes a window, averaged per window.
    Each,
}

impl std::str::FromStr for YawMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cycle" => Ok(YawMode::Cycle),
            "each" => Ok(YawMode::Each),
            _ => Err(format!("unknown yaw ensemble mode {s:?} (cycle or each)")),
        }
    }
}

impl std::fmt::Display for YawMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            YawMode::Cycle => "cycle",
            YawMode::Each => "each",
        })
    }
}

/// A network loaded for inference. It keeps no state between windows (the cycled turn is the
/// window's [`Window::index`]), so every stream's handle shares one copy of the weights.
#[derive(Clone)]
pub struct NetworkSource {
    shared: Arc<Network>,
}

struct Network {
    net: FastNet,
    info: WeightsInfo,
    /// The ensemble's turns.
    turns: Vec<UnitComplex<f64>>,
    mode: YawMode,
}

impl NetworkSource {
    /// Loads `path` (which must hold the `expected` network), folds it and compiles it for the
    /// engine to run as `inference` says.
    pub fn load(path: &Path, expected: &str, inference: Inference) -> Result<Self, WeightsError> {
        let (net, info) = weights::load(path, expected, &inference_device())?;
        // Canonical weights are equivariant in one pass: an ensemble would only repeat it.
        let n = if info.canonical_yaw {
            1
        } else {
            inference.yaw_ensemble.max(1)
        };
        Ok(NetworkSource {
            shared: Arc::new(Network {
                net: FastNet::for_runner(net.fold(), inference.kernel, inference.precision),
                info,
                turns: (0..n)
                    .map(|k| UnitComplex::new(std::f64::consts::TAU * k as f64 / n as f64))
                    .collect(),
                mode: inference.yaw_mode,
            }),
        })
    }

    pub fn info(&self) -> &WeightsInfo {
        &self.shared.info
    }
}

impl VelocitySource for NetworkSource {
    fn velocity(&mut self, window: &Window<'_>) -> Vector2<f64> {
        let mut out = Vec::with_capacity(1);
        self.velocities(std::slice::from_ref(window), &mut out);
        out[0]
    }

    fn velocities(&mut self, windows: &[Window<'_>], out: &mut Vec<Vector2<f64>>) {
        let Some(n) = windows.first().map(|w| w.samples.len()) else {
            return;
        };
        let network = &*self.shared;
        // Passes a window.
        let r = match network.mode {
            YawMode::Cycle => 1,
            YawMode::Each => network.turns.len(),
        };
        let inputs = network.info.inputs;
        let channels = inputs.channels();
        let mut x = Act::zeros(channels, windows.len() * r, n);
        let (mut window_in, mut one) = (vec![0.0f32; channels * n], vec![0.0f32; channels * n]);
        // What turns each pass's output back into the window's frame.
        let mut backs = Vec::with_capacity(windows.len() * r);
        for (w, window) in windows.iter().enumerate() {
            for (t, s) in window.samples.iter().enumerate() {
                inputs.write(&mut window_in, n, t, s.gyro, s.accel, &s.orientation);
            }
            inputs.finish(&mut window_in, n);
            let heading = if network.info.canonical_yaw {
                canonical::canonicalise(&mut window_in, n)
            } else {
                UnitComplex::identity()
            };
            let turns = match network.mode {
                YawMode::Cycle => {
                    let k = window.index % network.turns.len();
                    &network.turns[k..=k]
                }
                YawMode::Each => &network.turns[..],
            };
            for (k, turn) in turns.iter().enumerate() {
                one.copy_from_slice(&window_in);
                canonical::turn(&mut one, n, *turn);
                x.set_window(w * r + k, &one);
                backs.push(heading * turn.inverse());
            }
        }
        let turned: Vec<Vector2<f64>> = network.net.velocities(&x).collect();
        for (vs, backs) in turned.chunks_exact(r).zip(backs.chunks_exact(r)) {
            let sum: Vector2<f64> = vs.iter().zip(backs).map(|(v, back)| back * v).sum();
            out.push(sum / r as f64);
        }
    }

    fn span(&self) -> usize {
        match self.shared.mode {
            YawMode::Cycle => self.shared.turns.len(),
            YawMode::Each => 1,
        }
    }

    fn share(&self) -> Option<Box<dyn VelocitySource>> {
        Some(Box::new(self.clone()))
    }

    /// The weights' own twist error, with the window error model and the drift measured for
    /// this architecture's shipped weights where the weights carry none.
    fn measured_error(&self) -> Option<VelocityError> {
        let mut error = self.shared.info.velocity_error?;
        let shipped = self
            .shared
            .info
            .architecture
            .name()
            .parse::<Method>()
            .ok()
            .and_then(measured);
        error.drift = error.drift.or(shipped.and_then(|e| e.drift));
        error.window = error.window.or(shipped.and_then(|e| e.window));
        Some(error)
    }
}
