//! The Python extension `bbhec._core` (PyO3): a thin layer, arrays in, dicts out.
//!
//! The heavy work runs on a worker thread with the interpreter detached (`py.detach`); the
//! calling thread waits for the worker's message in slices of `progress_interval_s` (at most
//! 0.1 s, so it returns as soon as the solve ends), and between slices calls the Python progress
//! callback and checks for Ctrl-C, which sets the solver's cancel flag (the best answer so far
//! comes back with status "cancelled"). Quaternions do not cross this interface: rotations are
//! 3×3 matrices.

use crate::bound::lens_rows as core_lens_rows;
use crate::error::errors;
use crate::lp::{self, LpRow, Workspace};
use crate::options::Options;
use crate::problem::{Correspondence, Motion, Problem};
use crate::seed::seed_rotation as core_seed_rotation;
use crate::solution::{Progress, Solution};
use nalgebra::{Matrix3, Vector3};
use numpy::ndarray::{Array1, Array2};
use numpy::{
    IntoPyArray, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn check_shape(name: &str, shape: &[usize], want: &[Option<usize>], text: &str) -> PyResult<()> {
    let ok = shape.len() == want.len()
        && shape
            .iter()
            .zip(want)
            .all(|(s, w)| w.is_none_or(|w| *s == w));
    if ok {
        Ok(())
    } else {
        Err(value_error(format!(
            "{name}: expected shape {text}, got {shape:?}"
        )))
    }
}

fn finite(name: &str, values: impl IntoIterator<Item = f64>) -> PyResult<()> {
    if values.into_iter().all(f64::is_finite) {
        Ok(())
    } else {
        Err(value_error(format!("{name}: contains non-finite values")))
    }
}

fn matrix3(name: &str, a: &PyReadonlyArray2<f64>) -> PyResult<Matrix3<f64>> {
    check_shape(name, a.shape(), &[Some(3), Some(3)], "(3, 3)")?;
    let v = a.as_array();
    finite(name, v.iter().copied())?;
    Ok(Matrix3::from_fn(|r, c| v[[r, c]]))
}

fn vector3(name: &str, a: &PyReadonlyArray1<f64>) -> PyResult<Vector3<f64>> {
    check_shape(name, a.shape(), &[Some(3)], "(3,)")?;
    let v = a.as_array();
    finite(name, v.iter().copied())?;
    Ok(Vector3::new(v[0], v[1], v[2]))
}

fn motions(r_b: &PyReadonlyArray3<f64>, t_b: &PyReadonlyArray2<f64>) -> PyResult<Vec<Motion>> {
    check_shape("R_B", r_b.shape(), &[None, Some(3), Some(3)], "(M, 3, 3)")?;
    let m = r_b.shape()[0];
    check_shape(
        "t_B",
        t_b.shape(),
        &[Some(m), Some(3)],
        &format!("({m}, 3) like R_B"),
    )?;
    let (r, t) = (r_b.as_array(), t_b.as_array());
    finite("R_B", r.iter().copied())?;
    finite("t_B", t.iter().copied())?;
    Ok((0..m)
        .map(|k| Motion {
            rotation: Matrix3::from_fn(|i, j| r[[k, i, j]]),
            translation: Vector3::new(t[[k, 0]], t[[k, 1]], t[[k, 2]]),
        })
        .collect())
}

fn problem(
    rays_i: &PyReadonlyArray2<f64>,
    rays_j: &PyReadonlyArray2<f64>,
    motion_index: &PyReadonlyArray1<i64>,
    r_b: &PyReadonlyArray3<f64>,
    t_b: &PyReadonlyArray2<f64>,
    prior: Option<Matrix3<f64>>,
) -> PyResult<Problem> {
    check_shape("rays_i", rays_i.shape(), &[None, Some(3)], "(N, 3)")?;
    let n = rays_i.shape()[0];
    check_shape(
        "rays_j",
        rays_j.shape(),
        &[Some(n), Some(3)],
        &format!("({n}, 3) like rays_i"),
    )?;
    check_shape(
        "motion_index",
        motion_index.shape(),
        &[Some(n)],
        &format!("({n},) like rays_i"),
    )?;
    let (a, b, idx) = (
        rays_i.as_array(),
        rays_j.as_array(),
        motion_index.as_array(),
    );
    finite("rays_i", a.iter().copied())?;
    finite("rays_j", b.iter().copied())?;
    let motions = motions(r_b, t_b)?;
    let mut corrs = Vec::with_capacity(n);
    for k in 0..n {
        let m = idx[k];
        if m < 0 || m as usize >= motions.len() {
            return Err(value_error(format!(
                "motion_index[{k}] = {m} is out of range (there are {} motions)",
                motions.len()
            )));
        }
        corrs.push(Correspondence {
            ray_i: Vector3::new(a[[k, 0]], a[[k, 1]], a[[k, 2]]),
            ray_j: Vector3::new(b[[k, 0]], b[[k, 1]], b[[k, 2]]),
            motion: m as usize,
        });
    }
    Problem::new(motions, corrs, prior).map_err(|e| value_error(e.0))
}

fn options_from(dict: Option<&Bound<'_, PyDict>>) -> PyResult<Options> {
    let mut o = Options::default();
    let Some(dict) = dict else { return Ok(o) };
    for (key, value) in dict.iter() {
        let key: String = key.extract()?;
        let none = value.is_none();
        let float = |v: &Bound<'_, PyAny>| -> PyResult<f64> {
            v.extract::<f64>()
                .map_err(|_| value_error(format!("option {key}: expected a number, got {v}")))
        };
        match key.as_str() {
            "rel_tol" => o.rel_tol = float(&value)?,
            "abs_tol" => o.abs_tol = float(&value)?,
            "max_translation" => o.max_translation = if none { None } else { Some(float(&value)?) },
            "time_limit_s" => o.time_limit_s = if none { None } else { Some(float(&value)?) },
            "node_limit" => o.node_limit = if none { None } else { Some(value.extract()?) },
            "threads" => o.threads = value.extract()?,
            "seed" => o.seed = value.extract()?,
            "min_half_side" => o.min_half_side = float(&value)?,
            "lp_margin" => o.lp_margin = float(&value)?,
            "polish" => o.polish = value.extract()?,
            "sfm_seed" => o.sfm_seed = value.extract()?,
            "max_cut_rounds" => o.max_cut_rounds = value.extract()?,
            "second_order_half_side" => o.second_order_half_side = float(&value)?,
            "max_open_cubes" => o.max_open_cubes = value.extract()?,
            "second_order_lifted" => o.second_order_lifted = value.extract()?,
            "second_order_max_correspondences" => {
                o.second_order_max_correspondences = value.extract()?
            }
            "second_order_prefilter" => o.second_order_prefilter = value.extract()?,
            "second_order_tighten" => o.second_order_tighten = value.extract()?,
            "coarse_half_side" => o.coarse_half_side = float(&value)?,
            "coarse_max_correspondences" => o.coarse_max_correspondences = value.extract()?,
            "coarse_first_correspondences" => o.coarse_first_correspondences = value.extract()?,
            "target_error" => o.target_error = if none { None } else { Some(float(&value)?) },
            "progress_interval_s" => o.progress_interval_s = float(&value)?,
            other => return Err(value_error(format!("unknown option {other:?}"))),
        }
    }
    o.check().map_err(|e| value_error(e.0))?;
    Ok(o)
}

fn mat_to_py<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyAny> {
    Array2::from_shape_fn((3, 3), |(r, c)| m[(r, c)])
        .into_pyarray(py)
        .into_any()
}

fn vec_to_py<'py>(py: Python<'py>, v: &Vector3<f64>) -> Bound<'py, PyAny> {
    Array1::from_iter(v.iter().copied())
        .into_pyarray(py)
        .into_any()
}

fn progress_dict<'py>(py: Python<'py>, p: &Progress) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("upper_bound", p.upper_bound)?;
    d.set_item("lower_bound", p.lower_bound)?;
    d.set_item("gap", p.upper_bound - p.lower_bound)?;
    d.set_item("cubes_visited", p.cubes_visited)?;
    d.set_item("cubes_pruned", p.cubes_pruned)?;
    d.set_item("frontier", p.frontier)?;
    d.set_item("depth", p.depth)?;
    d.set_item("elapsed_s", p.elapsed_s)?;
    Ok(d)
}

fn solution_dict<'py>(py: Python<'py>, s: &Solution, o: &Options) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("R", mat_to_py(py, &s.rotation))?;
    d.set_item("t", vec_to_py(py, &s.translation))?;
    d.set_item("error", s.error)?;
    d.set_item("lower_bound", s.lower_bound)?;
    d.set_item("gap", s.gap)?;
    d.set_item("tolerance", s.tolerance)?;
    d.set_item("status", s.status.as_str())?;
    d.set_item(
        "errors",
        Array1::from_vec(s.errors.clone()).into_pyarray(py),
    )?;
    d.set_item(
        "support",
        Array1::from_iter(s.support.iter().map(|&k| k as i64)).into_pyarray(py),
    )?;
    d.set_item("max_translation", s.max_translation)?;
    let st = PyDict::new(py);
    st.set_item("cubes_visited", s.stats.cubes_visited)?;
    st.set_item("cubes_pruned", s.stats.cubes_pruned)?;
    st.set_item("lps", s.stats.lps)?;
    st.set_item("cut_rounds", s.stats.cut_rounds)?;
    st.set_item("witness_hits", s.stats.witness_hits)?;
    st.set_item("max_depth", s.stats.max_depth)?;
    st.set_item("min_size_cubes", s.stats.min_size_cubes)?;
    st.set_item("ub_updates", s.stats.ub_updates)?;
    st.set_item("staged_tests", s.stats.staged_tests)?;
    st.set_item("second_order_tests", s.stats.second_order_tests)?;
    st.set_item("second_order_pruned", s.stats.second_order_pruned)?;
    st.set_item("second_order_lps", s.stats.second_order_lps)?;
    st.set_item("full_after_mid_tests", s.stats.full_after_mid_tests)?;
    st.set_item("full_after_mid_pruned", s.stats.full_after_mid_pruned)?;
    st.set_item(
        "second_order_sibling_tests",
        s.stats.second_order_sibling_tests,
    )?;
    st.set_item(
        "second_order_sibling_pruned",
        s.stats.second_order_sibling_pruned,
    )?;
    st.set_item("depth_first_batches", s.stats.depth_first_batches)?;
    st.set_item("cubes_per_depth", s.stats.cubes_per_depth.clone())?;
    st.set_item("first_order_s", s.stats.first_order_s)?;
    st.set_item("second_order_s", s.stats.second_order_s)?;
    st.set_item("staged_s", s.stats.staged_s)?;
    st.set_item("wall_time_s", s.stats.wall_time_s)?;
    st.set_item("threads", s.stats.threads)?;
    d.set_item("stats", st)?;
    let op = PyDict::new(py);
    op.set_item("rel_tol", o.rel_tol)?;
    op.set_item("abs_tol", o.abs_tol)?;
    op.set_item("max_translation", s.max_translation)?;
    op.set_item("time_limit_s", o.time_limit_s)?;
    op.set_item("node_limit", o.node_limit)?;
    op.set_item("threads", s.stats.threads)?;
    op.set_item("seed", o.seed)?;
    op.set_item("min_half_side", o.min_half_side)?;
    op.set_item("lp_margin", o.lp_margin)?;
    op.set_item("polish", o.polish)?;
    op.set_item("sfm_seed", o.sfm_seed)?;
    op.set_item("max_cut_rounds", o.max_cut_rounds)?;
    op.set_item("second_order_half_side", o.second_order_half_side)?;
    op.set_item("max_open_cubes", o.max_open_cubes)?;
    op.set_item("second_order_lifted", o.second_order_lifted)?;
    op.set_item(
        "second_order_max_correspondences",
        o.second_order_max_correspondences,
    )?;
    op.set_item("second_order_prefilter", o.second_order_prefilter)?;
    op.set_item("second_order_tighten", o.second_order_tighten)?;
    op.set_item("coarse_half_side", o.coarse_half_side)?;
    op.set_item("coarse_max_correspondences", o.coarse_max_correspondences)?;
    op.set_item(
        "coarse_first_correspondences",
        o.coarse_first_correspondences,
    )?;
    op.set_item("target_error", o.target_error)?;
    op.set_item("progress_interval_s", o.progress_interval_s)?;
    d.set_item("options", op)?;
    Ok(d)
}

/// Globally optimal L∞ solve; see `_core.pyi`.
#[pyfunction]
#[pyo3(signature = (rays_i, rays_j, motion_index, R_B, t_B, options=None, prior_rotation=None, progress=None))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn solve<'py>(
    py: Python<'py>,
    rays_i: PyReadonlyArray2<'py, f64>,
    rays_j: PyReadonlyArray2<'py, f64>,
    motion_index: PyReadonlyArray1<'py, i64>,
    R_B: PyReadonlyArray3<'py, f64>,
    t_B: PyReadonlyArray2<'py, f64>,
    options: Option<Bound<'py, PyDict>>,
    prior_rotation: Option<PyReadonlyArray2<'py, f64>>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let prior = prior_rotation
        .as_ref()
        .map(|p| matrix3("prior_rotation", p))
        .transpose()?;
    let problem = problem(&rays_i, &rays_j, &motion_index, &R_B, &t_B, prior)?;
    let mut opts = options_from(options.as_ref())?;
    let cancel = Arc::new(AtomicBool::new(false));
    let latest: Arc<Mutex<Option<Progress>>> = Arc::new(Mutex::new(None));
    opts.cancel = Some(cancel.clone());
    let sink = latest.clone();
    opts.progress = Some(Arc::new(move |p: &Progress| {
        *sink.lock().unwrap() = Some(p.clone());
    }));
    // Wait for the answer in slices: the worker's message wakes us at once when it finishes
    // (no polling latency added to short solves); between slices, progress and Ctrl-C.
    let slice = Duration::from_secs_f64(opts.progress_interval_s.clamp(0.01, 0.1));
    let worker_opts = opts.clone();
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let done_rx = Mutex::new(done_rx); // shared with the detached closure
    let handle = std::thread::Builder::new()
        .name("bbhec-solve".into())
        .spawn(move || {
            let r = crate::bnb::solve(&problem, &worker_opts);
            let _ = done_tx.send(());
            r
        })
        .map_err(|e| value_error(format!("cannot start the solver thread: {e}")))?;
    let mut callback_error: Option<PyErr> = None;
    // Once the callback raised (an error, or a KeyboardInterrupt taken as a cancel) it is not
    // called again: the search is stopping.
    let mut callback_stopped = false;
    loop {
        let finished = py.detach(|| match done_rx.lock().unwrap().recv_timeout(slice) {
            Ok(()) | Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => true,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => false,
        });
        let snapshot = latest.lock().unwrap().take();
        if let (Some(p), Some(cb)) = (snapshot, progress.as_ref()) {
            if !callback_stopped {
                if let Err(e) = cb.call1((progress_dict(py, &p)?,)) {
                    cancel.store(true, Ordering::Relaxed);
                    callback_stopped = true;
                    // Ctrl-C while the user's callback runs arrives as a KeyboardInterrupt
                    // raised inside it: the same cancel as a Ctrl-C between calls (status
                    // "cancelled", the best answer so far), not a callback error.
                    if !e.is_instance_of::<pyo3::exceptions::PyKeyboardInterrupt>(py) {
                        callback_error = Some(e);
                    }
                }
            }
        }
        if py.check_signals().is_err() {
            // Ctrl-C: stop the search; the best answer so far comes back as "cancelled".
            cancel.store(true, Ordering::Relaxed);
        }
        if finished {
            break;
        }
    }
    let result = handle
        .join()
        .map_err(|_| value_error("the solver thread panicked"))?;
    if let Some(e) = callback_error {
        return Err(e);
    }
    let sol = result.map_err(value_error)?;
    solution_dict(py, &sol, &opts)
}

/// Exact per-correspondence errors (radians); see `_core.pyi`.
#[pyfunction]
#[allow(non_snake_case)]
fn evaluate<'py>(
    py: Python<'py>,
    rays_i: PyReadonlyArray2<'py, f64>,
    rays_j: PyReadonlyArray2<'py, f64>,
    motion_index: PyReadonlyArray1<'py, i64>,
    R_B: PyReadonlyArray3<'py, f64>,
    t_B: PyReadonlyArray2<'py, f64>,
    R: PyReadonlyArray2<'py, f64>,
    t: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyAny>> {
    let r = matrix3("R", &R)?;
    let t = vector3("t", &t)?;
    let p = problem_unchecked(&rays_i, &rays_j, &motion_index, &R_B, &t_B)?;
    let e = py.detach(|| errors(&p, &r, &t));
    Ok(Array1::from_vec(e).into_pyarray(py).into_any())
}

/// A problem without the observability test (scoring and rows need no observability).
fn problem_unchecked(
    rays_i: &PyReadonlyArray2<f64>,
    rays_j: &PyReadonlyArray2<f64>,
    motion_index: &PyReadonlyArray1<i64>,
    r_b: &PyReadonlyArray3<f64>,
    t_b: &PyReadonlyArray2<f64>,
) -> PyResult<Problem> {
    match problem(rays_i, rays_j, motion_index, r_b, t_b, None) {
        Ok(p) => Ok(p),
        Err(e)
            if e.to_string().contains("unobservable")
                || e.to_string().contains("has no correspondences") =>
        {
            let (a, b, idx) = (
                rays_i.as_array(),
                rays_j.as_array(),
                motion_index.as_array(),
            );
            let corrs = (0..a.nrows())
                .map(|k| Correspondence {
                    ray_i: Vector3::new(a[[k, 0]], a[[k, 1]], a[[k, 2]]).normalize(),
                    ray_j: Vector3::new(b[[k, 0]], b[[k, 1]], b[[k, 2]]).normalize(),
                    motion: idx[k] as usize,
                })
                .collect();
            Ok(Problem {
                motions: motions(r_b, t_b)?,
                correspondences: corrs,
                prior_rotation: None,
            })
        }
        Err(e) => Err(e),
    }
}

/// The four lens rows of ALGORITHM.md §3 per correspondence; see `_core.pyi`.
#[pyfunction]
#[allow(non_snake_case, clippy::type_complexity)]
fn lens_rows<'py>(
    py: Python<'py>,
    rays_i: PyReadonlyArray2<'py, f64>,
    rays_j: PyReadonlyArray2<'py, f64>,
    motion_index: PyReadonlyArray1<'py, i64>,
    R_B: PyReadonlyArray3<'py, f64>,
    t_B: PyReadonlyArray2<'py, f64>,
    R_center: PyReadonlyArray2<'py, f64>,
    alpha: f64,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let r = matrix3("R_center", &R_center)?;
    if !(alpha.is_finite() && alpha >= 0.0) {
        return Err(value_error(format!(
            "alpha = {alpha}: must be finite and >= 0"
        )));
    }
    let p = problem_unchecked(&rays_i, &rays_j, &motion_index, &R_B, &t_B)?;
    let (rows, corr) = core_lens_rows(&p, &r, alpha);
    let a = Array2::from_shape_fn((rows.len(), 3), |(i, j)| rows[i].a[j]);
    let b = Array1::from_iter(rows.iter().map(|r| r.b));
    let c = Array1::from_iter(corr.iter().map(|&k| k as i64));
    Ok((
        a.into_pyarray(py).into_any(),
        b.into_pyarray(py).into_any(),
        c.into_pyarray(py).into_any(),
    ))
}

/// Our LP on given rows; see `_core.pyi`.
#[pyfunction]
#[pyo3(signature = (A, b, t_max, margin, seed=0))]
#[allow(non_snake_case)]
fn lp_feasible<'py>(
    py: Python<'py>,
    A: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray1<'py, f64>,
    t_max: f64,
    margin: f64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    check_shape("A", A.shape(), &[None, Some(3)], "(K, 3)")?;
    let k = A.shape()[0];
    check_shape("b", b.shape(), &[Some(k)], &format!("({k},) like A"))?;
    if !(t_max.is_finite() && t_max > 0.0) {
        return Err(value_error(format!(
            "t_max = {t_max}: must be finite and > 0"
        )));
    }
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(value_error(format!(
            "margin = {margin}: must be finite and >= 0"
        )));
    }
    let (a, bb) = (A.as_array(), b.as_array());
    finite("A", a.iter().copied())?;
    finite("b", bb.iter().copied())?;
    let rows: Vec<LpRow> = (0..k)
        .map(|i| LpRow {
            a: [a[[i, 0]], a[[i, 1]], a[[i, 2]]],
            b: bb[i],
        })
        .collect();
    let ans = lp::solve(&rows, t_max, margin, &[], seed, &mut Workspace::new());
    let d = PyDict::new(py);
    d.set_item("feasible", ans.feasible)?;
    d.set_item("t", Array1::from_vec(ans.t.to_vec()).into_pyarray(py))?;
    d.set_item("residual", ans.residual)?;
    d.set_item(
        "certificate",
        Array1::from_iter(ans.certificate.iter().map(|&k| k as i64)).into_pyarray(py),
    )?;
    Ok(d)
}

/// The rotation seed of ALGORITHM.md §5; see `_core.pyi`.
#[pyfunction]
#[pyo3(signature = (rays_i, rays_j, motion_index, R_B, t_B, R_cam_rel=None))]
#[allow(non_snake_case)]
fn seed_rotation<'py>(
    py: Python<'py>,
    rays_i: PyReadonlyArray2<'py, f64>,
    rays_j: PyReadonlyArray2<'py, f64>,
    motion_index: PyReadonlyArray1<'py, i64>,
    R_B: PyReadonlyArray3<'py, f64>,
    t_B: PyReadonlyArray2<'py, f64>,
    R_cam_rel: Option<PyReadonlyArray3<'py, f64>>,
) -> PyResult<Option<Bound<'py, PyAny>>> {
    let p = problem_unchecked(&rays_i, &rays_j, &motion_index, &R_B, &t_B)?;
    let rel: Option<Vec<Matrix3<f64>>> = match &R_cam_rel {
        None => None,
        Some(r) => {
            let m = p.motions.len();
            check_shape(
                "R_cam_rel",
                r.shape(),
                &[Some(m), Some(3), Some(3)],
                &format!("({m}, 3, 3)"),
            )?;
            let v = r.as_array();
            finite("R_cam_rel", v.iter().copied())?;
            Some(
                (0..m)
                    .map(|k| Matrix3::from_fn(|i, j| v[[k, i, j]]))
                    .collect(),
            )
        }
    };
    let r = py.detach(|| core_seed_rotation(&p, rel.as_deref()));
    Ok(r.map(|r| mat_to_py(py, &r)))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(lens_rows, m)?)?;
    m.add_function(wrap_pyfunction!(lp_feasible, m)?)?;
    m.add_function(wrap_pyfunction!(seed_rotation, m)?)?;
    Ok(())
}
