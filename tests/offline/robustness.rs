//! `eval --perturb`, the robustness check, on the shipped real walk.

use crate::common;

use common::{mall_walk, read_json, run, run_ok};

/// The cells of `method`'s line in the robustness table: "ATE / ratio" per column.
fn cells(stdout: &str, method: &str) -> Vec<String> {
    let table = &stdout[stdout
        .find("robustness, waypoint fixes")
        .expect("robustness table")..];
    let line = table
        .lines()
        .find(|l| l.split_whitespace().next() == Some(method))
        .unwrap_or_else(|| panic!("no {method} line in\n{table}"));
    let values: Vec<&str> = line.split_whitespace().skip(1).collect();
    values.chunks(3).map(|c| c.join(" ")).collect()
}

/// The tables of the bags as recorded are a plain `eval`'s; beside them, each method's error and
/// distance ratio under each perturbation: one that changes nothing (bounce=1) scores as
/// recorded, a gyro bias does not. The JSON and the TUM files keep every run under its label.
#[test]
fn eval_perturb_scores_each_perturbation_beside_the_recording() {
    let walk = mall_walk();
    let walk = walk.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("robustness.json");
    let plain = run_ok(&["eval", walk, "--method", "pdr"]);
    let perturbed = run_ok(&[
        "eval",
        walk,
        "--method",
        "pdr",
        "--perturb",
        "bounce=1,gyro-bias=2",
        "--json",
        json.to_str().unwrap(),
        "--tum",
        dir.path().to_str().unwrap(),
    ]);
    let plain = String::from_utf8(plain.stdout).unwrap();
    let stdout = String::from_utf8(perturbed.stdout).unwrap();
    assert!(stdout.starts_with(&plain), "{stdout}");
    let header = stdout.lines().find(|l| l.contains("as recorded")).unwrap();
    assert!(
        header.contains("bounce=1") && header.contains("gyro-bias=2"),
        "{header}"
    );
    let pdr = cells(&stdout, "pdr");
    assert_eq!(pdr.len(), 3, "{pdr:?}");
    assert_eq!(pdr[0], pdr[1], "bounce=1 changes nothing");
    assert_ne!(pdr[0], pdr[2], "a gyro bias turns PDR's heading");
    let rows = read_json(&json)["bags"].as_array().unwrap().clone();
    let methods: Vec<&str> = rows.iter().map(|r| r["method"].as_str().unwrap()).collect();
    assert_eq!(methods, ["pdr", "pdr+bounce=1", "pdr+gyro-bias=2"]);
    // Each run's trajectory under its bag's and method's labels, dots and all.
    for name in [
        "mall-walk.pdr.tum",
        "mall-walk+gyro-bias=2.gt.tum",
        "mall-walk+gyro-bias=2.pdr+gyro-bias=2.tum",
    ] {
        assert!(dir.path().join(name).is_file(), "no {name}");
    }
}

#[test]
fn an_unknown_or_out_of_range_perturbation_is_a_usage_error() {
    let walk = mall_walk();
    for bad in ["wobble=1", "tilt=90", "bounce"] {
        let out = run(&["eval", walk.to_str().unwrap(), "--perturb", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(bad), "{stderr}");
    }
}
