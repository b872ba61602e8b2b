//! How a run's Zenoh link is secured (TLS, user and password) and the Zenoh session of a run.

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use zenoh::Wait;

/// How a run's Zenoh link is secured; all empty = plain TCP, no authentication.
#[derive(Debug, Clone, Default)]
pub struct LinkSecurity {
    /// Hub of a `tls/` endpoint: PEM files of its certificate and private key.
    pub certificate: Option<PathBuf>,
    /// See [`LinkSecurity::certificate`].
    pub private_key: Option<PathBuf>,
    /// Spoke of a `tls/` endpoint: PEM file of the CA that signed the hub's certificate.
    pub root_ca: Option<PathBuf>,
    /// Hub: a file of `user:password` lines, who may join.
    pub dictionary: Option<PathBuf>,
    /// Spoke: the user and password it joins as.
    pub credentials: Option<(String, String)>,
}

impl LinkSecurity {
    /// A hub's, from the run's `pipeline` config.
    pub fn of_hub(p: &arcrl_shared::config::PipelineConfig) -> Self {
        let path = |s: &str| (!s.is_empty()).then(|| PathBuf::from(s));
        Self {
            certificate: path(&p.tls_certificate),
            private_key: path(&p.tls_private_key),
            dictionary: path(&p.auth_dictionary),
            ..Self::default()
        }
    }

    fn apply(&self, c: &mut zenoh::Config) -> Result<()> {
        let files = [
            ("transport/link/tls/listen_certificate", &self.certificate),
            ("transport/link/tls/listen_private_key", &self.private_key),
            ("transport/link/tls/root_ca_certificate", &self.root_ca),
            ("transport/auth/usrpwd/dictionary_file", &self.dictionary),
        ];
        for (key, file) in files {
            if let Some(f) = file {
                if !f.is_file() {
                    bail!("{} (for zenoh's {key}) is not a readable file", f.display());
                }
                set(c, key, serde_json::to_string(&f.display().to_string())?)?;
            }
        }
        if let Some((user, password)) = &self.credentials {
            set(c, "transport/auth/usrpwd/user", serde_json::to_string(user)?)?;
            set(c, "transport/auth/usrpwd/password", serde_json::to_string(password)?)?;
        }
        Ok(())
    }
}

/// How `arcrl join` (and the spoke bridge it starts) authenticates to a secured hub.
#[derive(Args, Debug, Clone, Default)]
pub struct JoinSecurity {
    /// For a `tls/` endpoint: PEM file of the certificate authority that signed the hub's
    /// certificate (`pipeline.tls_certificate`); the hub's certificate must name its address.
    #[arg(long, value_name = "PEM")]
    pub tls_root_ca: Option<PathBuf>,
    /// Join as this user of the hub's `pipeline.auth_dictionary`.
    #[arg(long, requires = "password_file")]
    pub user: Option<String>,
    /// File whose first line is the password of `--user` (a file, so that `ps` does not show it).
    #[arg(long, value_name = "FILE", requires = "user")]
    pub password_file: Option<PathBuf>,
}

impl JoinSecurity {
    /// The link security these flags ask for, the password read from its file.
    pub fn link(&self, endpoint: &str) -> Result<LinkSecurity> {
        if endpoint.starts_with("tls/") != self.tls_root_ca.is_some() {
            bail!("--tls-root-ca goes with a `tls/` endpoint and only with one (endpoint `{endpoint}`)");
        }
        let credentials = match (&self.user, &self.password_file) {
            (Some(user), Some(file)) => {
                let text = std::fs::read_to_string(file)
                    .with_context(|| format!("reading the password file {}", file.display()))?;
                let password = text.lines().next().unwrap_or("").trim().to_string();
                if password.is_empty() {
                    bail!("the password file {} is empty", file.display());
                }
                Some((user.clone(), password))
            }
            _ => None,
        };
        Ok(LinkSecurity { root_ca: self.tls_root_ca.clone(), credentials, ..LinkSecurity::default() })
    }

    /// The same flags, to pass on to a spoke bridge.
    pub fn args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut flag = |name: &str, v: String| a.extend([name.to_string(), v]);
        if let Some(ca) = &self.tls_root_ca {
            flag("--tls-root-ca", ca.display().to_string());
        }
        if let (Some(user), Some(file)) = (&self.user, &self.password_file) {
            flag("--user", user.clone());
            flag("--password-file", file.display().to_string());
        }
        a
    }
}

fn set(c: &mut zenoh::Config, k: &str, v: String) -> Result<()> {
    c.insert_json5(k, &v).map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
}

/// A Zenoh session of a run: peer mode, no multicast scouting, secured as `security` says, and
/// either listening on `listen` or connecting to `connect` (retrying while the other side is away).
pub fn open_session(
    listen: Option<&str>,
    connect: Option<&str>,
    security: &LinkSecurity,
) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    security.apply(&mut c)?;
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(&listen.into_iter().collect::<Vec<_>>())?)?;
    set(&mut c, "connect/endpoints", serde_json::to_string(&connect.into_iter().collect::<Vec<_>>())?)?;
    if connect.is_some() {
        // Keep trying to reach a hub that is away, instead of failing once.
        set(&mut c, "connect/timeout_ms", "-1".into())?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
    }
    zenoh::open(c).wait().map_err(|e| anyhow!("zenoh session ({listen:?} / {connect:?}): {e}"))
}
