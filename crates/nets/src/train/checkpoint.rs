//! A run's files: the checkpoint (tensors, optimiser, state), the best weights and, when kept,
//! every epoch's.

use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;
use burn::prelude::*;

use super::{TrainError, TrainState};
use crate::VelocityNet;
use crate::weights::Architecture;

pub(super) struct Files {
    pub(super) state: PathBuf,
    pub(super) model: PathBuf,
    pub(super) optimizer: PathBuf,
    pub(super) best: PathBuf,
    pub(super) epochs: PathBuf,
    pub(super) name: String,
}

impl Files {
    pub(super) fn new(dir: &Path, name: &str) -> Self {
        Files {
            state: dir.join("checkpoint.json"),
            model: dir.join("checkpoint.bpk"),
            optimizer: dir.join("optimizer.bpk"),
            best: dir.join(format!("{name}.bpk")),
            epochs: dir.join("epochs"),
            name: name.to_string(),
        }
    }

    /// The weights kept of epoch `n` (1-based).
    pub(super) fn epoch(&self, n: usize) -> PathBuf {
        self.epochs.join(format!("{}-ep{n:03}.bpk", self.name))
    }
}

pub(super) fn checkpoint_error(path: &Path, e: impl ToString) -> TrainError {
    TrainError::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// A network of `architecture` with the tensors of `path` (a checkpoint or weights file, cast to
/// the module's f32), on the training device.
pub(super) fn load_net(
    architecture: &Architecture,
    path: &Path,
    device: &Device,
) -> Result<VelocityNet, TrainError> {
    let record = burn::store::ModuleRecord::load(path).map_err(|e| checkpoint_error(path, e))?;
    architecture
        .init(device)
        .try_load_record(record)
        .map_err(|e| checkpoint_error(path, e))
}

pub(super) fn save_checkpoint(
    files: &Files,
    net: &VelocityNet,
    optim: &ModuleOptimizer,
    state: &TrainState,
) -> Result<(), TrainError> {
    // `valid` syncs BatchNorm running statistics, which a plain clone may hold unsynced.
    net.valid()
        .save_file(&files.model)
        .map_err(|e| checkpoint_error(&files.model, e))?;
    optim
        .to_record()
        .save(&files.optimizer)
        .map_err(|e| checkpoint_error(&files.optimizer, e))?;
    let json =
        serde_json::to_string_pretty(state).map_err(|e| checkpoint_error(&files.state, e))?;
    // Written last: a checkpoint.json always describes tensors already on disk.
    std::fs::write(&files.state, json).map_err(|e| checkpoint_error(&files.state, e))
}
