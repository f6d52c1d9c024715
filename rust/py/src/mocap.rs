//! Bindings of the motion capture readers: bytes in, plain dicts of lists and
//! float64 arrays out. Errors carry "line N: ..."; the Python layer adds the file name.

use std::borrow::Cow;

use numpy::{PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use retempo_core::mocap::{self, MocapError, Skeleton};

fn to_py(e: MocapError) -> PyErr {
    crate::error(e.to_string(), None, None, Some(e.line))
}

// The grammars are ASCII; stray bytes (e.g. Latin-1 in comments) must not stop a read.
// The strict validator is several times faster than the lossy one on valid
// text, so the lossy one only sees files that need it.
fn text(data: &[u8]) -> Cow<'_, str> {
    match std::str::from_utf8(data) {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => String::from_utf8_lossy(data),
    }
}

fn vec3<'py>(py: Python<'py>, v: &[[f64; 3]]) -> PyResult<Bound<'py, PyArray2<f64>>> {
    crate::pooled(py, v.iter().flatten().copied().collect(), v.len(), 3)
}

fn skeleton_dict<'py>(py: Python<'py>, sk: &Skeleton) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &sk.name)?;
    d.set_item("mass", sk.mass)?;
    d.set_item("length_scale", sk.length_scale)?;
    d.set_item("degrees", sk.degrees)?;
    let order: Vec<&str> = sk.root_order.iter().map(|x| x.as_str()).collect();
    d.set_item("root_order", order)?;
    d.set_item("root_axis", &sk.root_axis)?;
    d.set_item("root_position", sk.root_position.to_vec())?;
    d.set_item("root_orientation", sk.root_orientation.to_vec())?;
    let mut bones = Vec::with_capacity(sk.bones.len());
    for b in &sk.bones {
        let e = PyDict::new(py);
        e.set_item("name", &b.name)?;
        e.set_item("direction", b.direction.to_vec())?;
        e.set_item("length", b.length)?;
        e.set_item("axis", b.axis.to_vec())?;
        e.set_item("axis_order", &b.axis_order)?;
        let dofs: Vec<&str> = b.dofs.iter().map(|x| x.as_str()).collect();
        e.set_item("dofs", dofs)?;
        e.set_item("limits", b.limits.clone())?;
        e.set_item("parent", b.parent)?;
        e.set_item("line", b.line)?;
        bones.push(e);
    }
    d.set_item("bones", bones)?;
    Ok(d)
}

/// Parses an `.asf` file's bytes into a skeleton dict (file units).
#[pyfunction]
fn read_asf<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let sk = py
        .detach(|| mocap::asf::parse(&text(data)))
        .map_err(to_py)?;
    skeleton_dict(py, &sk)
}

/// Parses an `.amc` file's bytes against the skeleton in `skeleton` (the `.asf` bytes).
#[pyfunction]
fn read_amc<'py>(py: Python<'py>, data: &[u8], skeleton: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let sk = py
        .detach(|| mocap::asf::parse(&text(skeleton)))
        .map_err(|e| crate::error(e.to_string(), Some("skeleton"), None, Some(e.line)))?;
    let (amc, rot) = py
        .detach(|| {
            let amc = mocap::amc::parse(&text(data), &sk)?;
            let rot = mocap::amc::rotations(&sk, &amc);
            Ok((amc, rot))
        })
        .map_err(to_py)?;
    let d = PyDict::new(py);
    d.set_item("skeleton", skeleton_dict(py, &sk)?)?;
    d.set_item("first_frame", amc.first_frame)?;
    let n_joints = sk.bones.len() + 1;
    d.set_item(
        "rotations",
        crate::pooled(py, rot, amc.n_frames * n_joints, 4)?.reshape([amc.n_frames, n_joints, 4])?,
    )?;
    d.set_item("degrees", amc.degrees)?;
    d.set_item("fully_specified", amc.fully_specified)?;
    d.set_item("samples_per_second", amc.samples_per_second)?;
    d.set_item(
        "values",
        crate::pooled(py, amc.values, amc.n_frames, amc.n_channels)?,
    )?;
    Ok(d)
}

/// Parses a `.bvh` file's bytes (file units, angles in degrees).
#[pyfunction]
fn read_bvh<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let (b, rot) = py
        .detach(|| {
            let b = mocap::bvh::parse(&text(data))?;
            let rot = mocap::bvh::rotations(&b);
            Ok((b, rot))
        })
        .map_err(to_py)?;
    let d = PyDict::new(py);
    d.set_item("names", &b.names)?;
    d.set_item("parents", &b.parents)?;
    d.set_item("offsets", vec3(py, &b.offsets)?)?;
    let channels: Vec<Vec<&str>> = b
        .channels
        .iter()
        .map(|c| c.iter().map(|x| x.as_str()).collect())
        .collect();
    d.set_item("channels", channels)?;
    d.set_item("end_parents", &b.end_parents)?;
    d.set_item("end_offsets", vec3(py, &b.end_offsets)?)?;
    d.set_item("frame_time", b.frame_time)?;
    d.set_item(
        "rotations",
        crate::pooled(py, rot, b.n_frames * b.names.len(), 4)?.reshape([
            b.n_frames,
            b.names.len(),
            4,
        ])?,
    )?;
    d.set_item(
        "values",
        crate::pooled(py, b.values, b.n_frames, b.n_channels)?,
    )?;
    Ok(d)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_asf, m)?)?;
    m.add_function(wrap_pyfunction!(read_amc, m)?)?;
    m.add_function(wrap_pyfunction!(read_bvh, m)?)?;
    Ok(())
}
