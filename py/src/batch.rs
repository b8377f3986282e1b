//! Bindings of `trackcraft3r::batch` (the per-clip job `trackcraft3r batch` runs, used by the
//! `trackcraft3r.ray` workers) and `trackcraft3r::adapters` (which Vulkan adapter a
//! scheduler's GPU id means). Jobs, records and summaries cross as JSON text; the Python
//! package turns them into dicts.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use trackcraft3r::adapters::{self, Adapter};
use trackcraft3r::batch::{self, Batch, Exports, JobOptions, Record, Summary};
use trackcraft3r::eval::{ScoreOptions, Variant};
use trackcraft3r::internals::io::ply::PlyFormat;

use crate::geometry::PyGeometry;
use crate::tracker::PyTracker;
use crate::{to_py, value_err};

/// The jobs of a folder of clips or a JSON Lines manifest, as manifest lines with the paths
/// resolved (so a worker anywhere that mounts them alike can run them).
#[pyfunction]
pub(crate) fn list_jobs(input: PathBuf) -> PyResult<Vec<String>> {
    Ok(batch::jobs_from(&input)
        .map_err(to_py)?
        .iter()
        .map(|j| j.to_line())
        .collect())
}

/// Track one job (a manifest line) with `tracker` and commit its outputs to
/// `output/<name>/` atomically, `done.json` last; skip it when already done unless `force`.
/// A video or frame folder without depth and cameras gets them from `geometry` (a
/// `load_geometry()` model; without one such a clip fails, saying so).
/// Returns the clip's record as JSON (status "done", "skipped" or "failed" with "error").
#[pyfunction]
#[pyo3(signature = (tracker, job, output, *, force=false, preview=false, tapip3d=false, exr=false, ply=None, csv_grid=None, grid=None, viewer=false, defaults=None, model=String::new(), score=None, align="sim3", seed=0, geometry=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_job(
    py: Python<'_>,
    tracker: &PyTracker,
    job: &str,
    output: PathBuf,
    force: bool,
    preview: bool,
    tapip3d: bool,
    exr: bool,
    ply: Option<&str>,
    csv_grid: Option<usize>,
    grid: Option<usize>,
    viewer: bool,
    defaults: Option<&str>,
    model: String,
    score: Option<&str>,
    align: &str,
    seed: u64,
    geometry: Option<&PyGeometry>,
) -> PyResult<String> {
    let job = batch::parse_manifest_line(job, std::path::Path::new("")).map_err(to_py)?;
    let defaults = match defaults {
        None => JobOptions::default(),
        Some(s) => JobOptions::from_json_str(s).map_err(to_py)?,
    };
    let ply = match ply {
        None => None,
        Some("binary") => Some(PlyFormat::BinaryLittleEndian),
        Some("ascii") => Some(PlyFormat::Ascii),
        Some(other) => return Err(value_err(format!("ply `{other}`: use \"binary\" or \"ascii\""))),
    };
    if csv_grid == Some(0) || grid == Some(0) {
        return Err(value_err("grid steps must be at least 1"));
    }
    let score = match score {
        None => None,
        Some(v) => Some(ScoreOptions {
            variant: v.parse::<Variant>().map_err(to_py)?,
            alignment: ScoreOptions::alignment_named(align, seed).map_err(to_py)?,
        }),
    };
    batch::prepare_output(&output).map_err(to_py)?;
    let plan = Batch {
        output,
        exports: Exports {
            preview,
            tapip3d,
            exr,
            ply,
            csv_grid,
            grid,
            viewer,
        },
        defaults,
        force,
        model,
        score,
        geometry: geometry.map(|g| g.inner.clone()),
    };
    let tracker = tracker.inner.clone();
    let record = py.detach(move || batch::run_job(&tracker, &job, &plan));
    Ok(record.to_json().to_string())
}

/// Aggregate the records of a run (JSON texts from `run_job`) and write `summary.json` and
/// `failures.jsonl` into `output`. Returns the summary as JSON.
#[pyfunction]
pub(crate) fn write_summary(output: PathBuf, records: Vec<String>, wall_seconds: f64) -> PyResult<String> {
    let recs = records
        .iter()
        .map(|r| Record::from_json_str(r).map_err(to_py))
        .collect::<PyResult<Vec<_>>>()?;
    if !(wall_seconds.is_finite() && wall_seconds >= 0.0) {
        return Err(value_err("wall_seconds must be a non-negative number"));
    }
    let s = Summary::of(&recs, std::time::Duration::from_secs_f64(wall_seconds));
    s.write(&output).map_err(to_py)?;
    Ok(s.to_json().to_string())
}

fn adapter_dict<'py>(py: Python<'py>, a: &Adapter) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("index", a.index)?;
    d.set_item("name", &a.name)?;
    d.set_item("vendor", a.vendor)?;
    d.set_item("device", a.device)?;
    d.set_item("device_type", &a.device_type)?;
    d.set_item("backend", &a.backend)?;
    d.set_item("driver", &a.driver)?;
    d.set_item("pci_bus_id", &a.pci_bus_id)?;
    Ok(d)
}

fn adapter_from_dict(i: usize, d: &Bound<'_, PyDict>) -> PyResult<Adapter> {
    let num = |k: &str, default: usize| -> PyResult<usize> {
        match d.get_item(k)? {
            Some(v) => v
                .extract::<usize>()
                .map_err(|e| value_err(format!("adapter `{k}`: {e}"))),
            None => Ok(default),
        }
    };
    let text = |k: &str, default: &str| -> PyResult<String> {
        match d.get_item(k)? {
            Some(v) => v
                .extract::<String>()
                .map_err(|e| value_err(format!("adapter `{k}`: {e}"))),
            None => Ok(default.to_string()),
        }
    };
    let id = |k: &str| -> PyResult<u32> {
        u32::try_from(num(k, 0)?).map_err(|_| value_err(format!("adapter `{k}` does not fit 32 bits")))
    };
    Ok(Adapter {
        index: num("index", i)?,
        name: text("name", "")?,
        vendor: id("vendor")?,
        device: id("device")?,
        device_type: text("device_type", "DiscreteGpu")?,
        backend: text("backend", "Vulkan")?,
        driver: text("driver", "")?,
        pci_bus_id: text("pci_bus_id", "")?,
    })
}

/// The GPU adapters of this machine: dicts with ``index`` (what ``load(adapter=...)``
/// takes), ``name``, ``vendor``, ``device``, ``device_type``, ``backend``, ``driver`` and
/// ``pci_bus_id``.
#[pyfunction]
pub(crate) fn list_adapters(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    let list = py.detach(adapters::list);
    list.iter().map(|a| adapter_dict(py, a)).collect()
}

/// The index of the adapter a scheduler's GPU id means (a physical index, a UUID or a PCI
/// bus id), matched by PCI bus id through ``nvidia_smi`` (the text of ``nvidia-smi
/// --query-gpu=index,uuid,pci.bus_id --format=csv,noheader``) when given; ``adapters``
/// (dicts as ``list_adapters`` returns) replaces this machine's list, e.g. in tests.
#[pyfunction]
#[pyo3(signature = (gpu, nvidia_smi=None, adapters=None))]
pub(crate) fn adapter_for_gpu(
    py: Python<'_>,
    gpu: &str,
    nvidia_smi: Option<&str>,
    adapters: Option<Vec<Bound<'_, PyDict>>>,
) -> PyResult<usize> {
    let list = match adapters {
        Some(l) => l
            .iter()
            .enumerate()
            .map(|(i, d)| adapter_from_dict(i, d))
            .collect::<PyResult<Vec<_>>>()?,
        None => py.detach(adapters::list),
    };
    let smi = nvidia_smi
        .map(adapters::parse_nvidia_smi)
        .transpose()
        .map_err(to_py)?
        .unwrap_or_default();
    adapters::adapter_for_gpu(&list, gpu, &smi).map_err(to_py)
}

/// The ``ordinal``-th GPU the process may use as its scheduler named it: that entry of
/// ``cuda_visible_devices`` (the value of ``CUDA_VISIBLE_DEVICES``), or ``ordinal`` itself.
#[pyfunction]
#[pyo3(signature = (ordinal, cuda_visible_devices=None))]
pub(crate) fn visible_device(ordinal: usize, cuda_visible_devices: Option<&str>) -> PyResult<String> {
    adapters::visible_device(ordinal, cuda_visible_devices).map_err(to_py)
}
