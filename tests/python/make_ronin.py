"""Writes a RoNIN-layout sequence folder (data.hdf5 + info.json) with known values.

Usage: make_ronin.py OUT_DIR

200 Hz for 10 s from device time 1000 s. The phone walks along the Tango frame's x axis at
1 m/s; game_rv is a constant 90-degree yaw (stored w, x, y, z); acce holds gravity plus the
calibration that info.json undoes. Some datasets are gzip-chunked, as h5py users often write them.
"""
import json
import sys
from pathlib import Path

import h5py
import numpy as np

out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
n = 2000
t = 1000.0 + np.arange(n) / 200.0
half = np.sqrt(0.5)
game_rv = np.tile([half, 0.0, 0.0, half], (n, 1))  # w, x, y, z: 90 degrees about z
gyro = np.tile([0.01, 0.02, 0.03], (n, 1))
bias = np.array([0.1, 0.2, 0.3])
scale = np.array([1.01, 1.0, 1.0])
acce = np.tile([0.0, 0.0, 9.81], (n, 1)) / scale + bias
pos = np.stack([t - 1000.0, np.zeros(n), np.zeros(n)], axis=1)
tango_ori = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
pos[500] = np.nan  # a lost Tango frame: dropped from the ground truth

with h5py.File(out / "data.hdf5", "w") as f:
    f.create_dataset("synced/time", data=t)
    f.create_dataset("synced/gyro", data=gyro, compression="gzip", chunks=True)
    f.create_dataset("synced/gyro_uncalib", data=gyro + 0.5)
    f.create_dataset("synced/acce", data=acce, compression="gzip", chunks=True)
    f.create_dataset("synced/game_rv", data=game_rv)
    f.create_dataset("pose/tango_pos", data=pos)
    f.create_dataset("pose/tango_ori", data=tango_ori, compression="gzip", chunks=True)

info = {
    "type": "annotated",
    "device": "test",
    "start_frame": 10,
    "imu_acce_bias": bias.tolist(),
    "imu_acce_scale": scale.tolist(),
    # w, x, y, z: the IMU phone sits rotated 180 degrees about z on the Tango phone.
    "start_calibration": [0.0, 0.0, 0.0, 1.0],
}
(out / "info.json").write_text(json.dumps(info))
