//! φ and ψ for Python: evaluated offline from a source's safetensors files ([`PhiNet`]), or asked
//! of a live run's representation server over its iceoryx2 services ([`PhiClient`]).

use crate::arrays;
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::env::make_env;
use arcrl_shared::ipc::{self, Limits, Transport};
use arcrl_shared::nn::{InferScratch, Mlp};
use arcrl_shared::phi::{self as shared_phi, PhiError};
use arcrl_shared::repr::{identity_params, phi_network, Method, ReprConfig};
use arcrl_shared::run_dir::RunDir;
use numpy::{PyArray, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyTimeoutError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Rows per rayon task when a large batch is embedded offline; smaller batches stay on the
/// calling thread.
const PARALLEL_ROWS: usize = 2048;

/// The directories a relative `source` is looked up in, in order: as given, under `$ARCRL_ROOT`,
/// under the checkout the package was built from, and, for a bare name, among the shipped sources.
fn locate(source: &str) -> PyResult<PathBuf> {
    let p = PathBuf::from(source);
    let mut tried = vec![p.clone()];
    if p.is_relative() {
        let mut roots: Vec<PathBuf> = std::env::var_os("ARCRL_ROOT").map(PathBuf::from).into_iter().collect();
        roots.push(PathBuf::from(crate::BUILT_IN));
        for r in roots {
            tried.push(r.join(&p));
            tried.push(r.join("deploy/pretrained").join(&p));
        }
    }
    if let Some(found) = tried.iter().find(|d| d.join("config.toml").is_file()) {
        // Without the `../..` of the built-in root, as a person would write it.
        return Ok(found.canonicalize().unwrap_or_else(|_| found.clone()));
    }
    let places: Vec<String> = tried.iter().map(|d| d.display().to_string()).collect();
    Err(PyFileNotFoundError::new_err(format!(
        "`{source}` is not a run directory or source (no config.toml in any of: {}); set ARCRL_ROOT \
         to the repository to find the shipped sources by name",
        places.join(", ")
    )))
}

/// The run config in `dir/config.toml`.
fn run_config(dir: &Path) -> PyResult<TrainConfig> {
    let path = RunDir::new(dir).config();
    if !path.is_file() {
        return Err(PyFileNotFoundError::new_err(format!(
            "{}: no config.toml; is it a run directory?",
            dir.display()
        )));
    }
    config::load(&path.display().to_string(), &[])
        .map_err(|e| PyValueError::new_err(format!("{}: {e}", path.display())))
}

fn parse_method(method: &str) -> PyResult<Method> {
    Method::parse(method).map_err(PyValueError::new_err)
}

/// A φ (states → latents) or ψ (latents → states) network with its parameters, evaluated in this
/// process. Call it on float32 rows: `(n, input_dim)` → `(n, output_dim)`, or one row `(input_dim,)`
/// → `(output_dim,)`.
#[pyclass(module = "arcrl._arcrl", frozen)]
pub struct PhiNet {
    net: Mlp,
    params: Vec<f32>,
    version: u64,
    kind: &'static str,
    method: Method,
    path: Option<String>,
    source: String,
    scratch: Mutex<InferScratch>,
}

impl PhiNet {
    /// Evaluates the network on checked rows into `out`.
    fn eval(&self, x: &[f32], out: &mut [f32]) {
        let (din, dout) = (self.net.input_dim(), self.net.output_dim());
        let rows = x.len() / din;
        if rows < 2 * PARALLEL_ROWS {
            match self.scratch.try_lock() {
                Ok(mut s) => self.net.infer(&self.params, x, out, &mut s),
                // Another thread is evaluating with the shared scratch: use one of its own.
                Err(_) => self.net.infer(&self.params, x, out, &mut InferScratch::default()),
            }
            return;
        }
        x.par_chunks(PARALLEL_ROWS * din)
            .zip(out.par_chunks_mut(PARALLEL_ROWS * dout))
            .for_each_init(InferScratch::default, |s, (xc, oc)| self.net.infer(&self.params, xc, oc, s));
    }
}

/// Embeds `states` with `eval` into a fresh array: the shape checks and the numpy plumbing that
/// [`PhiNet`] and [`PhiClient`] share.
fn map_rows<'py>(
    py: Python<'py>,
    states: &Bound<'py, PyAny>,
    din: usize,
    dout: usize,
    what: &str,
    eval: impl FnOnce(&[f32], &mut [f32]) -> PyResult<()>,
) -> PyResult<Bound<'py, PyAny>> {
    let arr = arrays::float32(states, what)?;
    let (rows, single) = arrays::rows_of(arr.shape(), din, what)?;
    let x = arr.as_slice()?;
    arrays::check_finite(x, din, what)?;
    let out = PyArray::<f32, _>::zeros(py, [rows, dout], false);
    // SAFETY: the array was just made here and no other reference to it exists yet.
    eval(x, unsafe { out.as_slice_mut() }?)?;
    if single {
        return out.reshape([dout]).map(Bound::into_any);
    }
    Ok(out.into_any())
}

#[pymethods]
impl PhiNet {
    /// The network applied to float32 rows (other floating dtypes are converted).
    fn __call__<'py>(&self, py: Python<'py>, states: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let what = if self.kind == "psi" { "latents" } else { "states" };
        map_rows(py, states, self.net.input_dim(), self.net.output_dim(), what, |x, out| {
            py.detach(|| self.eval(x, out));
            Ok(())
        })
    }

    /// Width of an input row (the state dimension for φ, the latent one for ψ).
    #[getter]
    fn input_dim(&self) -> usize {
        self.net.input_dim()
    }

    /// Width of an output row.
    #[getter]
    fn output_dim(&self) -> usize {
        self.net.output_dim()
    }

    /// The φ version the file holds (ψ: the version of the φ it decodes); 0 for `state`.
    #[getter]
    fn version(&self) -> u64 {
        self.version
    }

    /// `"phi"` or `"psi"`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind
    }

    /// The representation method (`arc`, `vae`, `slowness`, `predictive`, `inverse`, `state`).
    #[getter]
    fn method(&self) -> &'static str {
        self.method.name()
    }

    /// The safetensors file it was read from (None for `state`, the identity).
    #[getter]
    fn path(&self) -> Option<String> {
        self.path.clone()
    }

    /// The source or run directory.
    #[getter]
    fn source(&self) -> String {
        self.source.clone()
    }

    /// Layer widths, input first.
    #[getter]
    fn layers(&self) -> Vec<usize> {
        self.net.sizes.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "PhiNet({} of `{}` from {}, version {}, layers {:?})",
            self.kind,
            self.method.name(),
            self.source,
            self.version,
            self.net.sizes
        )
    }
}

/// φ (`psi = false`) or ψ of `method` in the source or run at `source`, as the downstream runs
/// pick it: the server's own file when the source fitted that method, else the baseline fitted
/// beside it.
fn load(source: &str, method: &str, psi: bool) -> PyResult<PhiNet> {
    let method = parse_method(method)?;
    let dir = locate(source)?;
    let cfg = run_config(&dir)?;
    let spec = make_env(&cfg.env, &cfg.env_config).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let sd = spec.spec().state_dim;
    let kind = if psi { "psi" } else { "phi" };
    let source_name = dir.display().to_string();
    if method == Method::State {
        let net = phi_network(sd, &ReprConfig { method, ..ReprConfig::default() });
        return Ok(PhiNet {
            net,
            params: identity_params(sd),
            version: 0,
            kind,
            method,
            path: None,
            source: source_name,
            scratch: Mutex::default(),
        });
    }
    let run = RunDir::new(&dir);
    let (own, baseline) = if psi { (run.psi(), run.psi_of(method)) } else { (run.phi(), run.phi_of(method)) };
    let path = if cfg.repr.method == method && own.is_file() {
        own
    } else if baseline.is_file() {
        baseline
    } else {
        let symbol = if psi { "ψ" } else { "φ" };
        return Err(PyFileNotFoundError::new_err(format!(
            "{source_name} has no {symbol} for `{}` (neither {} nor {})",
            method.name(),
            own.display(),
            baseline.display()
        )));
    };
    let loaded = if psi { shared_phi::load_psi(&path) } else { shared_phi::load_phi(&path) };
    let (net, params, version) = loaded.map_err(|e| PyValueError::new_err(e.to_string()))?;
    let (dim, side) = if psi { (net.output_dim(), "output") } else { (net.input_dim(), "input") };
    if dim != sd {
        return Err(PyValueError::new_err(format!(
            "{}: a {kind} of {side} dimension {dim}, but the source's environment {} has states of {sd}",
            path.display(),
            cfg.env
        )));
    }
    Ok(PhiNet {
        net,
        params,
        version,
        kind,
        method,
        path: Some(path.display().to_string()),
        source: source_name,
        scratch: Mutex::default(),
    })
}

/// φ of `method` from a source (`deploy/pretrained/<name>`, a bare shipped name, or a run
/// directory), evaluated offline.
#[pyfunction]
#[pyo3(signature = (source, method = "arc"))]
pub fn load_phi(source: &str, method: &str) -> PyResult<PhiNet> {
    load(source, method, false)
}

/// The decoder ψ (latents → states) of `method`'s φ from a source, evaluated offline.
#[pyfunction]
#[pyo3(signature = (source, method = "arc"))]
pub fn load_psi(source: &str, method: &str) -> PyResult<PhiNet> {
    load(source, method, true)
}

/// The client's iceoryx2 ports, moved into a closure that runs without the GIL on the thread
/// that owns them.
struct OnThisThread<'a>(&'a mut shared_phi::PhiClient);
// SAFETY: `Python::detach` runs its closure on the calling thread, the one `PhiClient`
// (`unsendable`) is bound to; the ports never reach another thread.
unsafe impl Send for OnThisThread<'_> {}

/// A client of a live run's representation server: φ(s) (or ψ) asked over the run's iceoryx2
/// services, and the newest published φ followed and evaluated in this process.
#[pyclass(module = "arcrl._arcrl", unsendable)]
pub struct PhiClient {
    client: Option<shared_phi::PhiClient>,
    transport: Option<Transport>,
    run_dir: String,
    prefix: String,
    kind: &'static str,
    input_dim: usize,
    output_dim: usize,
    max_request: usize,
    timeout: Duration,
    version: Option<u64>,
}

fn phi_error(e: PhiError, run: &str) -> PyErr {
    match e {
        PhiError::Timeout(t) => PyTimeoutError::new_err(format!(
            "no answer from the representation server of {run} within {:.3} s (is the run still going?)",
            t.as_secs_f64()
        )),
        PhiError::Refused { status, message } => PyValueError::new_err(format!(
            "the representation server refused the request ({status:?}): {message}"
        )),
        PhiError::BadInput(m) => PyValueError::new_err(m),
        other => PyRuntimeError::new_err(other.to_string()),
    }
}

fn seconds(what: &str, s: f64) -> PyResult<Duration> {
    if !(s.is_finite() && s > 0.0) {
        return Err(PyValueError::new_err(format!("{what} must be a finite number of seconds > 0, got {s}")));
    }
    Ok(Duration::from_secs_f64(s))
}

impl PhiClient {
    fn live(&mut self) -> PyResult<&mut shared_phi::PhiClient> {
        self.client.as_mut().ok_or_else(|| PyRuntimeError::new_err("the PhiClient is closed"))
    }

    /// φ of checked rows from the server, in requests of at most the server's limit; the version
    /// of the last answer.
    fn ask(&mut self, py: Python<'_>, x: &[f32], out: &mut [f32], timeout: Duration) -> PyResult<u64> {
        let (din, dout, max, run) = (self.input_dim, self.output_dim, self.max_request, self.run_dir.clone());
        let client = OnThisThread(self.live()?);
        let answer = py.detach(move || {
            let c = client;
            let mut version = 0;
            for (xc, oc) in x.chunks(max * din).zip(out.chunks_mut(max * dout)) {
                let e = c.0.query(xc, timeout)?;
                if e.data.len() != oc.len() {
                    return Err(PhiError::BadInput(format!(
                        "the server answered {} floats for {} states of latent width {dout}",
                        e.data.len(),
                        xc.len() / din
                    )));
                }
                oc.copy_from_slice(&e.data);
                version = e.version;
            }
            Ok(version)
        });
        let version = answer.map_err(|e| phi_error(e, &run))?;
        self.version = Some(version);
        Ok(version)
    }

    /// Takes newer published weights; waits up to `timeout` for the first ones.
    fn follow_or_wait(&mut self, timeout: Duration) -> PyResult<u64> {
        let start = Instant::now();
        loop {
            let c = self.live()?;
            c.follow().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            if let Some(v) = c.local_version() {
                return Ok(v);
            }
            if start.elapsed() > timeout {
                return Err(PyTimeoutError::new_err(format!(
                    "no {} weights published by the representation server of {} within {:.3} s",
                    self.kind,
                    self.run_dir,
                    timeout.as_secs_f64()
                )));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

#[pymethods]
impl PhiClient {
    /// A client of the run at `run_dir` (its `config.toml` names the iceoryx2 prefix, the
    /// environment and φ's shape); `decoder` = ψ instead of φ. Waits up to `connect_timeout`
    /// seconds for the server to answer, then raises `TimeoutError`; `timeout` bounds every later
    /// request.
    #[new]
    #[pyo3(signature = (run_dir, decoder = false, timeout = 5.0, connect_timeout = 10.0))]
    fn new(
        py: Python<'_>,
        run_dir: PathBuf,
        decoder: bool,
        timeout: f64,
        connect_timeout: f64,
    ) -> PyResult<Self> {
        let timeout = seconds("timeout", timeout)?;
        let connect = seconds("connect_timeout", connect_timeout)?;
        let cfg = run_config(&run_dir)?;
        let run = run_dir.display().to_string();
        if !cfg.repr.enabled {
            return Err(PyValueError::new_err(format!(
                "{run} runs no representation server (`repr.enabled = false` in its config.toml)"
            )));
        }
        let prefix = cfg.pipeline.prefix.clone();
        if prefix.is_empty() {
            return Err(PyValueError::new_err(format!(
                "{run}: its config.toml names no iceoryx2 prefix (`pipeline.prefix`); is it a run `arcrl up` started?"
            )));
        }
        // A finished run has removed its files: opening its services would create new ones for
        // nothing, so wait for the run's files to exist first.
        let start = Instant::now();
        while ipc::leftover_files(&prefix).is_empty() {
            if start.elapsed() > connect {
                return Err(PyTimeoutError::new_err(format!(
                    "no live representation server for {run}: nothing of its iceoryx2 prefix `{prefix}` on \
                     this host within {:.3} s (the run has ended or not started)",
                    connect.as_secs_f64()
                )));
            }
            py.detach(|| std::thread::sleep(Duration::from_millis(20)));
            py.check_signals()?;
        }
        let spec = make_env(&cfg.env, &cfg.env_config).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let sd = spec.spec().state_dim;
        let runtime = |e: ipc::TransportError| PyRuntimeError::new_err(format!("{run}: {e}"));
        let name = format!("python-{}", std::process::id());
        let transport =
            Transport::new(&prefix, &name, Limits { actors: cfg.pipeline.actors }).map_err(runtime)?;
        let client = if decoder {
            shared_phi::PhiClient::decoder(&transport, sd, &cfg.repr)
        } else {
            shared_phi::PhiClient::new(&transport, sd, &cfg.repr)
        }
        .map_err(runtime)?;
        let output_dim = client.network().0.output_dim();
        let input_dim = client.state_dim();
        let mut me = Self {
            client: Some(client),
            transport: Some(transport),
            run_dir: run,
            prefix,
            kind: if decoder { "psi" } else { "phi" },
            input_dim,
            output_dim,
            max_request: cfg.repr.max_request_states,
            timeout,
            version: None,
        };
        // The first answer proves a live server (its files may be a crashed run's).
        let probe = vec![0.0; input_dim];
        let mut out = vec![0.0; output_dim];
        loop {
            let left = connect.saturating_sub(start.elapsed());
            match me.ask(
                py,
                &probe,
                &mut out,
                left.clamp(Duration::from_millis(50), Duration::from_millis(500)),
            ) {
                Ok(_) => break,
                Err(e) if e.is_instance_of::<PyTimeoutError>(py) && start.elapsed() < connect => {
                    py.check_signals()?;
                }
                Err(e) if e.is_instance_of::<PyTimeoutError>(py) => {
                    return Err(PyTimeoutError::new_err(format!(
                        "no live representation server for {}: its services under prefix `{}` did not answer \
                         within {:.3} s",
                        me.run_dir,
                        me.prefix,
                        connect.as_secs_f64()
                    )))
                }
                Err(e) => return Err(e),
            }
        }
        Ok(me)
    }

    /// `(embeddings, version)`: the server's answer for float32 rows of states (ψ: latents),
    /// split into requests of at most the run's `repr.max_request_states`.
    fn query<'py>(&mut self, py: Python<'py>, states: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyTuple>> {
        let (din, dout, timeout) = (self.input_dim, self.output_dim, self.timeout);
        let what = if self.kind == "psi" { "latents" } else { "states" };
        let mut version = 0;
        let out = map_rows(py, states, din, dout, what, |x, out| {
            version = self.ask(py, x, out, timeout)?;
            Ok(())
        })?;
        PyTuple::new(py, [out, version.into_pyobject(py)?.into_any()])
    }

    /// Takes the newest published weights if a newer version arrived; returns that version, or
    /// None when nothing new came.
    fn follow(&mut self) -> PyResult<Option<u64>> {
        self.live()?.follow().map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// φ of float32 rows evaluated in this process with the newest published weights (followed
    /// first; waits up to `timeout` for the first ones).
    fn embed<'py>(&mut self, py: Python<'py>, states: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let version = self.follow_or_wait(self.timeout)?;
        let (din, dout) = (self.input_dim, self.output_dim);
        let what = if self.kind == "psi" { "latents" } else { "states" };
        let client = self.live()?;
        let out = map_rows(py, states, din, dout, what, |x, out| {
            let (net, params) = client.network();
            let params = params.ok_or_else(|| PyRuntimeError::new_err("followed weights vanished"))?;
            net.infer(params, x, out, &mut InferScratch::default());
            Ok(())
        })?;
        self.version = Some(version);
        Ok(out)
    }

    /// [`PhiClient::embed`]: what the wrappers call.
    fn __call__<'py>(&mut self, py: Python<'py>, states: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        self.embed(py, states)
    }

    /// The φ version of the last answer or embedding (None before the first).
    #[getter]
    fn version(&self) -> Option<u64> {
        self.version
    }

    /// The version of the newest weights followed so far (None before the first).
    #[getter]
    fn local_version(&mut self) -> PyResult<Option<u64>> {
        Ok(self.live()?.local_version())
    }

    /// Width of an input row.
    #[getter]
    fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// Width of an output row.
    #[getter]
    fn output_dim(&self) -> usize {
        self.output_dim
    }

    /// `"phi"` or `"psi"`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind
    }

    /// The run's iceoryx2 prefix.
    #[getter]
    fn prefix(&self) -> String {
        self.prefix.clone()
    }

    /// The run directory.
    #[getter]
    fn run_dir(&self) -> String {
        self.run_dir.clone()
    }

    /// Seconds of each of `count` round trips of `states` by the Rust client itself, timed in
    /// Rust: what the Python call adds is the difference (for the benchmark).
    fn rust_round_trips(
        &mut self,
        py: Python<'_>,
        states: &Bound<'_, PyAny>,
        count: usize,
    ) -> PyResult<Vec<f64>> {
        let arr = arrays::float32(states, "states")?;
        let din = self.input_dim;
        arrays::rows_of(arr.shape(), din, "states")?;
        let x = arr.as_slice()?.to_vec();
        let (timeout, run) = (self.timeout, self.run_dir.clone());
        let client = OnThisThread(self.live()?);
        let times = py.detach(move || {
            let c = client;
            (0..count)
                .map(|_| {
                    let t = Instant::now();
                    c.0.query(&x, timeout).map(|_| t.elapsed().as_secs_f64())
                })
                .collect::<Result<Vec<f64>, PhiError>>()
        });
        times.map_err(|e| phi_error(e, &run))
    }

    /// Closes the client's ports (also done when it is garbage-collected).
    fn close(&mut self) {
        self.client = None;
        self.transport = None;
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Closes the client at the end of a `with` block.
    #[pyo3(signature = (*_args))]
    fn __exit__(&mut self, _args: &Bound<'_, PyTuple>) -> bool {
        self.close();
        false
    }

    fn __repr__(&self) -> String {
        format!(
            "PhiClient({} of {}, prefix `{}`, {} → {}, version {:?})",
            self.kind, self.run_dir, self.prefix, self.input_dim, self.output_dim, self.version
        )
    }
}
