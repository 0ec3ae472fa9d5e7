//! A fleet closed by mutual TLS: every link, in both directions, presents a
//! certificate signed by the fleet's own authority, and its common name is
//! who is on the link. Unlike Zenoh's one-way user/password check, both
//! ends of a TLS link learn the other's name, so every member (peer,
//! client or router) can hold the per-robot access-control list: robot R
//! (common name `<fleet>/<R>`) may write only its own keys, in a peer mesh
//! too (README, "A closed fleet").
//!
//! A fleet's TLS directory, as `auditrl fleet-certs` writes it:
//!
//! | file                 | what                                         | who needs it  |
//! |----------------------|----------------------------------------------|---------------|
//! | `ca.pem`             | the fleet's certificate authority            | every member  |
//! | `ca.key`             | its private key: issues certificates         | the operator  |
//! | `roster.txt`         | the fleet's robots and routers, one per line | every member  |
//! | `<name>/cert.pem`    | a member's certificate (CN `<fleet>/<name>`) | that member   |
//! | `<name>/key.pem`     | its private key                              | that member   |
//!
//! `<name>` is a robot id (`3`: robot 3) or a router's name (`router`).
//! A roster name bound to a robot may write that robot's keys; any other
//! roster name is a router, trusted to relay the fleet's writes (in a
//! fleet through a router, every write reaches a client on its link to the
//! router); a certificate of the authority that the roster does not name
//! may read the fleet and write nothing.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{json, Value};

use crate::identity::{bound_robot, check_member_name, member_of, robot_user};
use crate::link::LinkError;
use crate::message::RobotId;

/// The longest roster a member reads (lines): the access-control list
/// holds one subject per name.
pub const MAX_ROSTER: usize = 4096;

/// The environment variable Zenoh reads its runtimes' settings from, once,
/// when its first runtime starts.
pub use zenoh_runtime::ZENOH_RUNTIME_ENV as ZENOH_RUNTIME;

/// Zenoh's runtimes with every link's reads and writes on one thread: the
/// TX runtime handed over to a one-thread RX runtime (RX has two threads
/// by default). zenoh-link-tls 1.10 reads and writes one rustls connection
/// from two tasks at once (eclipse-zenoh/zenoh#2557, open), a data race:
/// of two TLS agents each replaying 722 samples as fast as they can, one
/// aborted in 12 of 100 runs ("memory allocation of 140007813738632 bytes
/// failed" in rustls' `check_error`), and in 0 of 140 with this setting
/// (`comms/scripts/tls_race.sh`). On one thread no two polls of a link
/// overlap.
pub const SERIAL_LINK_IO: &str = "(tx: (handover: rx), rx: (worker_threads: 1))";

/// Sets Zenoh's runtimes to [`SERIAL_LINK_IO`] unless `ZENOH_RUNTIME` is
/// set already. Call it first thing in `main`, before any Zenoh session
/// or other thread starts: it sets an environment variable.
pub fn serialize_link_io() {
    if std::env::var_os(ZENOH_RUNTIME).is_none() {
        std::env::set_var(ZENOH_RUNTIME, SERIAL_LINK_IO);
    }
}

/// Refuses a `ZENOH_RUNTIME` that Zenoh cannot read, naming it: Zenoh
/// reads it when its first runtime starts and panics on a malformed one.
/// Call it before any other thread starts (it swaps the panic hook).
pub fn check_zenoh_runtime() -> Result<(), LinkError> {
    let Ok(value) = std::env::var(ZENOH_RUNTIME) else {
        return Ok(());
    };
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let read = std::panic::catch_unwind(|| {
        let _ = &*zenoh_runtime::ZRUNTIME_PARAM;
    });
    std::panic::set_hook(hook);
    read.map_err(|panic| {
        let why = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("unreadable");
        LinkError::Config(format!(
            "{ZENOH_RUNTIME}={value:?}: not Zenoh's runtime settings, e.g. {SERIAL_LINK_IO:?} ({why})"
        ))
    })
}

/// Whether this process's Zenoh runtimes are [`SERIAL_LINK_IO`].
pub fn link_io_is_serial() -> bool {
    std::env::var(ZENOH_RUNTIME).is_ok_and(|v| v == SERIAL_LINK_IO)
}

/// The files of one member of a fleet closed by TLS.
#[derive(Debug, Clone)]
pub struct FleetTls {
    /// The fleet's authority: links only to and from its certificates.
    pub ca_file: PathBuf,
    pub cert_file: PathBuf,
    pub key_file: PathBuf,
    /// The common names allowed to write (robots) or relay (routers).
    pub roster_file: PathBuf,
}

impl FleetTls {
    /// Member `name`'s files in a fleet TLS directory (module docs).
    pub fn in_dir(dir: &Path, name: &str) -> Self {
        Self {
            ca_file: dir.join("ca.pem"),
            cert_file: dir.join(name).join("cert.pem"),
            key_file: dir.join(name).join("key.pem"),
            roster_file: dir.join("roster.txt"),
        }
    }

    /// Refuses a missing file, naming it, before Zenoh reads them.
    pub fn check_files(&self) -> Result<(), LinkError> {
        for f in [
            &self.ca_file,
            &self.cert_file,
            &self.key_file,
            &self.roster_file,
        ] {
            if !f.is_file() {
                return Err(LinkError::Config(format!(
                    "{}: no such file (the fleet's TLS files: auditrl fleet-certs)",
                    f.display()
                )));
            }
        }
        Ok(())
    }

    /// Zenoh's `transport/link/tls`: this member's certificate on the
    /// links it accepts and on the links it opens, a certificate of the
    /// fleet's authority required from the other end of both. Names are not
    /// checked against addresses: the identity is the common name.
    pub fn zenoh_config(&self) -> Value {
        let (cert, key) = (self.cert_file.display(), self.key_file.display());
        json!({
            "root_ca_certificate": self.ca_file.display().to_string(),
            "listen_certificate": cert.to_string(),
            "listen_private_key": key.to_string(),
            "connect_certificate": cert.to_string(),
            "connect_private_key": key.to_string(),
            "enable_mtls": true,
            "verify_name_on_connect": false,
            // An expired certificate loses its open links, not only new ones.
            "close_link_on_expiration": true,
        })
    }
}

/// The common names of a roster file, refusing a malformed line by number.
pub fn read_roster(path: &Path, fleet: &str) -> Result<Vec<String>, LinkError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| LinkError::Config(format!("{}: {e}", path.display())))?;
    let mut names = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let name = line.trim();
        if name.is_empty() || name.starts_with('#') {
            continue;
        }
        if member_of(name, fleet).is_none() || names.len() == MAX_ROSTER {
            return Err(LinkError::Config(format!(
                "{}:{}: expected {fleet}/<robot id or router name> (at most {MAX_ROSTER} lines), got {name:?}",
                path.display(),
                i + 1
            )));
        }
        names.push(name.to_string());
    }
    Ok(names)
}

/// The subject common name of a PEM certificate file.
pub fn common_name(cert_file: &Path) -> Result<String, LinkError> {
    let bad = |why: String| LinkError::Config(format!("{}: {why}", cert_file.display()));
    let text = std::fs::read(cert_file).map_err(|e| bad(e.to_string()))?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&text)
        .map_err(|e| bad(format!("not a PEM certificate ({e})")))?;
    let cert = pem
        .parse_x509()
        .map_err(|e| bad(format!("not an X.509 certificate ({e})")))?;
    let cn = cert.subject().iter_common_name().next();
    cn.and_then(|cn| cn.as_str().ok())
        .map(str::to_string)
        .ok_or_else(|| bad("no common name".into()))
}

/// An error of issuing certificates, naming the file.
fn cert_error(path: &Path, e: impl std::fmt::Display) -> LinkError {
    LinkError::Certificates(format!("{}: {e}", path.display()))
}

/// Writes a fleet TLS directory (module docs) for `members` (robot ids or
/// router names), valid for `days` days: a new authority if `dir` has none,
/// else certificates from the one there. Refuses to overwrite a member's
/// files, naming them; adds new members to the roster.
pub fn issue(dir: &Path, fleet: &str, members: &[String], days: u32) -> Result<(), LinkError> {
    crate::keys::check_fleet_name(fleet).map_err(LinkError::Certificates)?;
    for (i, m) in members.iter().enumerate() {
        if members[..i].contains(m) {
            return Err(LinkError::Certificates(format!("member {m} named twice")));
        }
        if !check_member_name(m) {
            return Err(LinkError::Certificates(format!(
                "member name {m:?}: a robot id or a router name of letters, digits, '-' or '_'"
            )));
        }
        if dir.join(m).exists() {
            return Err(LinkError::Certificates(format!(
                "{}: exists; a member's certificate is issued once",
                dir.join(m).display()
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| cert_error(dir, e))?;
    let roster = dir.join("roster.txt");
    if roster.exists() {
        // Names of another fleet would make every member refuse the roster.
        read_roster(&roster, fleet).map_err(|e| LinkError::Certificates(e.to_string()))?;
    }
    let issuer = authority(dir, fleet, days)?;
    let mut names = match roster.exists() {
        true => std::fs::read_to_string(&roster).map_err(|e| cert_error(&roster, e))?,
        false => format!("# fleet {fleet}: robots and routers (auditrl fleet-certs)\n"),
    };
    for m in members {
        let cn = format!("{fleet}/{m}");
        let key = KeyPair::generate().map_err(|e| cert_error(dir, e))?;
        let mut params = validity(days);
        params.distinguished_name.push(DnType::CommonName, &cn);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = params
            .signed_by(&key, &issuer)
            .map_err(|e| cert_error(dir, e))?;
        let member = dir.join(m);
        std::fs::create_dir_all(&member).map_err(|e| cert_error(&member, e))?;
        write_secret(&member.join("key.pem"), &key.serialize_pem())?;
        let cert_file = member.join("cert.pem");
        std::fs::write(&cert_file, cert.pem()).map_err(|e| cert_error(&cert_file, e))?;
        names.push_str(&cn);
        names.push('\n');
    }
    std::fs::write(&roster, names).map_err(|e| cert_error(&roster, e))
}

/// The fleet's authority in `dir`: the one there, or a new one.
fn authority(dir: &Path, fleet: &str, days: u32) -> Result<Issuer<'static, KeyPair>, LinkError> {
    let (ca_pem, ca_key) = (dir.join("ca.pem"), dir.join("ca.key"));
    if ca_pem.exists() {
        let key = std::fs::read_to_string(&ca_key).map_err(|e| cert_error(&ca_key, e))?;
        let key = KeyPair::from_pem(&key).map_err(|e| cert_error(&ca_key, e))?;
        let pem = std::fs::read_to_string(&ca_pem).map_err(|e| cert_error(&ca_pem, e))?;
        return Issuer::from_ca_cert_pem(&pem, key).map_err(|e| cert_error(&ca_pem, e));
    }
    let key = KeyPair::generate().map_err(|e| cert_error(&ca_key, e))?;
    let mut params = validity(days);
    params.distinguished_name.push(
        DnType::CommonName,
        format!("auditrl fleet {fleet} authority"),
    );
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let cert = params
        .self_signed(&key)
        .map_err(|e| cert_error(&ca_pem, e))?;
    write_secret(&ca_key, &key.serialize_pem())?;
    std::fs::write(&ca_pem, cert.pem()).map_err(|e| cert_error(&ca_pem, e))?;
    Ok(Issuer::new(params, key))
}

/// Certificate parameters valid from a day ago (clock skew between
/// robots) for `days` days.
fn validity(days: u32) -> CertificateParams {
    let now = time::OffsetDateTime::now_utc();
    let mut params = CertificateParams::default();
    params.distinguished_name = rcgen::DistinguishedName::new();
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(days.into());
    params
}

/// Writes a private key readable by its owner alone.
fn write_secret(path: &Path, pem: &str) -> Result<(), LinkError> {
    use std::io::Write;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut f = options.open(path).map_err(|e| cert_error(path, e))?;
    f.write_all(pem.as_bytes()).map_err(|e| cert_error(path, e))
}

/// Refuses a certificate whose common name is bound to another robot or
/// fleet than the member's (its name: the robot id, or a router's).
pub fn check_own_certificate(tls: &FleetTls, fleet: &str, robot: RobotId) -> Result<(), LinkError> {
    let cn = common_name(&tls.cert_file)?;
    if member_of(&cn, fleet).is_some() && bound_robot(&cn).is_none_or(|(_, r)| r == robot) {
        return Ok(());
    }
    Err(LinkError::Config(format!(
        "{}: the certificate of {cn} cannot open robot {robot} of fleet {fleet} (its name would be {})",
        tls.cert_file.display(),
        robot_user(fleet, robot)
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleet_directory_names_each_member_once() {
        let dir = std::env::temp_dir().join(format!("auditrl-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        issue(&dir, "lab", &["0".into(), "1".into(), "router".into()], 30).unwrap();
        assert_eq!(
            read_roster(&dir.join("roster.txt"), "lab").unwrap(),
            ["lab/0", "lab/1", "lab/router"]
        );
        let one = FleetTls::in_dir(&dir, "1");
        one.check_files().unwrap();
        assert_eq!(common_name(&one.cert_file).unwrap(), "lab/1");
        check_own_certificate(&one, "lab", 1).unwrap();
        let e = check_own_certificate(&one, "lab", 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("lab/1 cannot open robot 2"), "{e}");
        assert!(check_own_certificate(&one, "other", 1).is_err());
        // A router's certificate opens any member id (it is bound to none).
        check_own_certificate(&FleetTls::in_dir(&dir, "router"), "lab", 99).unwrap();
        // Issued once; a later member is signed by the same authority.
        let e = issue(&dir, "lab", &["1".into()], 30).unwrap_err();
        assert!(e.to_string().contains("issued once"), "{e}");
        let ca = std::fs::read(dir.join("ca.pem")).unwrap();
        issue(&dir, "lab", &["2".into()], 30).unwrap();
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        assert_eq!(
            read_roster(&dir.join("roster.txt"), "lab").unwrap().len(),
            4
        );
        // A malformed roster line is refused by number.
        for bad in ["lab/*", "lab/07", "other/1", "lab/a/b"] {
            std::fs::write(dir.join("bad.txt"), format!("lab/0\n{bad}\n")).unwrap();
            let e = read_roster(&dir.join("bad.txt"), "lab").unwrap_err();
            assert!(e.to_string().contains("bad.txt:2"), "{bad}: {e}");
        }
        assert!(issue(&dir, "lab", &["07".into()], 30).is_err());
        // Another fleet's members do not go into this fleet's roster.
        let e = issue(&dir, "other", &["5".into()], 30).unwrap_err();
        assert!(e.to_string().contains("roster.txt:2"), "{e}");
        let e = common_name(&dir.join("roster.txt")).unwrap_err();
        assert!(e.to_string().contains("not a PEM certificate"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
