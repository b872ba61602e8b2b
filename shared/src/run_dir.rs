//! The layout of a run directory `runs/<run>/`, owned here so that every process and command
//! agrees on where a run's files are:
//!
//! ```text
//! config.toml                     the resolved run configuration
//! metrics.jsonl                   one metrics record a line (see `metrics`)
//! tensorboard/<process>/          TensorBoard event files
//! logs/<process>.log              each process's standard output and error
//! checkpoints/learner.safetensors the learner's whole state (every iteration)
//! checkpoints/policy.safetensors  the policy snapshot consumers load
//! checkpoints/phi.safetensors     the newest φ
//! checkpoints/repserver.safetensors  the representation server's whole state
//! repr/dataset.safetensors        the representation dataset at the end of the run
//! plots/                          figures and their numbers
//! ```

use std::path::{Path, PathBuf};

/// A run directory; every path of a run's files comes from here.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root` (nothing is created).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory itself.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The resolved run configuration.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// A grid's run only: the preset and overrides `arcrl experiment run` started it with.
    pub fn experiment_settings(&self) -> PathBuf {
        self.root.join("experiment-run.toml")
    }

    /// The metrics records of every process.
    pub fn metrics(&self) -> PathBuf {
        self.root.join("metrics.jsonl")
    }

    /// The TensorBoard event files of `process`.
    pub fn tensorboard(&self, process: &str) -> PathBuf {
        self.root.join("tensorboard").join(process)
    }

    /// The folder of the processes' logs.
    pub fn logs(&self) -> PathBuf {
        self.root.join("logs")
    }

    /// The log of process `name`.
    pub fn log(&self, name: &str) -> PathBuf {
        self.logs().join(format!("{name}.log"))
    }

    /// The folder of checkpoints.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The learner's whole state, written every iteration before the version is published.
    pub fn learner_state(&self) -> PathBuf {
        self.checkpoints().join("learner.safetensors")
    }

    /// The policy snapshot that consumers (figures, downstream runs) load.
    pub fn policy(&self) -> PathBuf {
        self.checkpoints().join("policy.safetensors")
    }

    /// The newest φ.
    pub fn phi(&self) -> PathBuf {
        self.checkpoints().join("phi.safetensors")
    }

    /// A baseline representation fitted offline on this run's dataset by `arcrl source`, beside
    /// the server's own φ; downstream runs serve it with `downstream.representation`.
    pub fn phi_of(&self, method: crate::repr::Method) -> PathBuf {
        self.checkpoints().join(format!("phi-{}.safetensors", method.name()))
    }

    /// The decoder ψ (latent → state) of the newest φ, fitted beside it.
    pub fn psi(&self) -> PathBuf {
        self.checkpoints().join("psi.safetensors")
    }

    /// ψ of a baseline fitted offline by `arcrl source`, beside [`RunDir::phi_of`].
    pub fn psi_of(&self, method: crate::repr::Method) -> PathBuf {
        self.checkpoints().join(format!("psi-{}.safetensors", method.name()))
    }

    /// A hierarchical run's commander: the frozen GCP and goal map its high level commands
    /// through ([`crate::env::commanded::Commander`]).
    pub fn commander(&self) -> PathBuf {
        self.checkpoints().join("commander")
    }

    /// A downstream run's starting policy: the source's GCP, copied in when the run starts.
    pub fn initial_policy(&self) -> PathBuf {
        self.checkpoints().join("initial_policy.safetensors")
    }

    /// The policy of `version` a deterministic run's representation server refits with (the
    /// learner writes it at each refit point; the server removes it once that refit is kept).
    pub fn refit_policy(&self, version: u64) -> PathBuf {
        self.checkpoints().join(format!("refit-policy-v{version}.safetensors"))
    }

    /// The representation server's whole state (optimisers, random stream, dataset).
    pub fn repserver_state(&self) -> PathBuf {
        self.checkpoints().join("repserver.safetensors")
    }

    /// The folder of the representation's data.
    pub fn repr(&self) -> PathBuf {
        self.root.join("repr")
    }

    /// The representation dataset saved at the end of a run.
    pub fn dataset(&self) -> PathBuf {
        self.repr().join("dataset.safetensors")
    }

    /// A sample of the dataset's states kept in a source (`arcrl source`): what k-means clusters
    /// and what ψ is fitted on, for downstream runs that have no dataset.
    pub fn states(&self) -> PathBuf {
        self.repr().join("states.safetensors")
    }

    /// The folder of figures.
    pub fn plots(&self) -> PathBuf {
        self.root.join("plots")
    }

    /// The figure or number file `name` (e.g. `latent_maps.png`).
    pub fn plot(&self, name: &str) -> PathBuf {
        self.plots().join(name)
    }
}

impl AsRef<Path> for RunDir {
    fn as_ref(&self) -> &Path {
        &self.root
    }
}
