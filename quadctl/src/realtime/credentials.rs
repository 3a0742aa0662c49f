//! A split run's TLS credentials (`bridge::credentials` names the files and what Zenoh does
//! with them), created here on first use: a certificate authority of the run's own and a
//! certificate per side, signed by it. Keys are written owner-only (0600) in a directory
//! only the owner can enter (0700), each file renamed into place so a crash never leaves a
//! half-written one. Nothing here is ever committed: the default directory is under the
//! user's configuration, outside any checkout.

use anyhow::{bail, Context, Result};
use bridge::credentials::{cert_file, common_name, key_file, needed, CA_CERT, CA_KEY};
use bridge::role::Role;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// `$XDG_CONFIG_HOME/quadctl/hil`, else `$HOME/.config/quadctl/hil`.
pub fn default_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_CONFIG_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .filter(|v| !v.is_empty())
                .map(|h| PathBuf::from(h).join(".config"))
        })?;
    Some(base.join("quadctl").join("hil"))
}

fn write_private(dir: &Path, name: &str, bytes: &[u8], mode: u32) -> Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&tmp)
        .with_context(|| format!("{}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("{}", tmp.display()))?;
    // The mode asked for whatever the umask (the supervisor runs under 077).
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("{}", tmp.display()))?;
    std::fs::rename(&tmp, dir.join(name)).with_context(|| format!("{}", dir.join(name).display()))
}

fn leaf(role: Role, issuer: &Issuer<'_, KeyPair>) -> Result<(String, String)> {
    let cn = common_name(role);
    let mut p = CertificateParams::new(vec![cn.to_string()]).context("certificate parameters")?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.use_authority_key_identifier_extension = true;
    p.key_usages.push(KeyUsagePurpose::DigitalSignature);
    // Either side may listen or connect: both uses.
    p.extended_key_usages
        .push(ExtendedKeyUsagePurpose::ServerAuth);
    p.extended_key_usages
        .push(ExtendedKeyUsagePurpose::ClientAuth);
    let key = KeyPair::generate().context("a key pair")?;
    let cert = p.signed_by(&key, issuer).context("signing a certificate")?;
    Ok((cert.pem(), key.serialize_pem()))
}

/// Creates the credentials in `dir`: a new certificate authority and both sides' certificates.
/// Refuses to overwrite an authority already there.
pub fn create(dir: &Path) -> Result<()> {
    if dir.join(CA_CERT).exists() {
        bail!(
            "{}: credentials exist already ({CA_CERT}); remove the directory to make new ones",
            dir.display()
        );
    }
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .with_context(|| format!("creating {}", dir.display()))?;
    let mut ca = CertificateParams::new(Vec::<String>::new()).context("CA parameters")?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name
        .push(DnType::CommonName, "quadctl split-run CA");
    ca.key_usages.push(KeyUsagePurpose::KeyCertSign);
    ca.key_usages.push(KeyUsagePurpose::CrlSign);
    ca.key_usages.push(KeyUsagePurpose::DigitalSignature);
    let ca_key = KeyPair::generate().context("the CA's key pair")?;
    let ca_cert = ca.self_signed(&ca_key).context("the CA's certificate")?;
    let ca_key_pem = ca_key.serialize_pem();
    let issuer = Issuer::new(ca, ca_key);
    let mut files = vec![
        (CA_KEY.to_string(), ca_key_pem, 0o600),
        (CA_CERT.to_string(), ca_cert.pem(), 0o644),
    ];
    for role in [Role::Plant, Role::Controller] {
        let (cert, key) = leaf(role, &issuer)?;
        files.push((key_file(role).to_string(), key, 0o600));
        files.push((cert_file(role).to_string(), cert, 0o644));
    }
    // The authority last: its certificate is what marks the directory complete.
    files.rotate_left(2);
    for (name, pem, mode) in files {
        write_private(dir, &name, pem.as_bytes(), mode)?;
    }
    Ok(())
}

/// The credentials a side of `role` runs with: the plant side (which hosts the run) creates
/// them on first use; the controller side needs them copied from where they were made (on one
/// host, both sides share the directory and nothing is copied). Returns whether they were made
/// now.
pub fn ensure(dir: &Path, role: Role) -> Result<bool> {
    let made = if role == Role::Plant && !dir.join(CA_CERT).exists() {
        create(dir)?;
        true
    } else {
        false
    };
    check(dir, role)?;
    Ok(made)
}

/// Every file a side of `role` needs is in `dir`, and its key and the directory are the
/// user's alone (as ssh insists): a key others can read is no credential.
pub fn check(dir: &Path, role: Role) -> Result<()> {
    if let Some(f) = bridge::credentials::missing(dir, role) {
        match role {
            Role::Controller => bail!(
                "--credentials {}: {f} is missing. The controller side needs {} from the plant host's credentials directory (docs/hil.md, \"Credentials\")",
                dir.display(),
                needed(role).join(", ")
            ),
            Role::Plant => bail!(
                "--credentials {}: {f} is missing, though {CA_CERT} is there: an incomplete directory (remove it to have new credentials made, then copy the controller's part again)",
                dir.display()
            ),
        }
    }
    // SAFETY: no preconditions.
    let uid = unsafe { libc::geteuid() };
    for p in [dir.to_path_buf(), dir.join(key_file(role))] {
        let m = std::fs::metadata(&p).with_context(|| format!("{}", p.display()))?;
        if m.uid() != uid || m.mode() & 0o077 != 0 {
            bail!(
                "--credentials: {} is mode {:o}, owner uid {}: it must be this user's ({uid}) and closed to others (chmod 700 on the directory, 600 on the keys)",
                p.display(),
                m.mode() & 0o777,
                m.uid()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_others_can_read_is_refused() {
        let d = tempfile::tempdir().expect("tempdir");
        let dir = d.path().join("hil");
        create(&dir).expect("created");
        let key = dir.join("controller.key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        let e = format!("{:#}", check(&dir, Role::Controller).expect_err("open key"));
        assert!(e.contains("controller.key") && e.contains("644"), "{e}");
        check(&dir, Role::Plant).expect("the plant's key is still closed");
    }

    #[test]
    fn the_plant_side_creates_owner_only_keys_and_the_controller_side_finds_them() {
        let d = tempfile::tempdir().expect("tempdir");
        let dir = d.path().join("hil");
        let err = ensure(&dir, Role::Controller).expect_err("nothing there yet");
        assert!(format!("{err:#}").contains("ca.pem is missing"), "{err:#}");
        assert!(ensure(&dir, Role::Plant).expect("created"));
        assert!(!ensure(&dir, Role::Plant).expect("kept"));
        assert!(!ensure(&dir, Role::Controller).expect("found"));
        let mode = |f: &str| {
            std::fs::metadata(dir.join(f))
                .expect(f)
                .permissions()
                .mode()
                & 0o777
        };
        for k in [CA_KEY, "plant.key", "controller.key"] {
            assert_eq!(mode(k), 0o600, "{k}");
        }
        assert_eq!(
            std::fs::metadata(&dir).expect("dir").permissions().mode() & 0o777,
            0o700
        );
        let pem = std::fs::read_to_string(dir.join("controller.pem")).expect("cert");
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"), "{pem}");
        assert!(
            create(&dir).is_err(),
            "an existing authority is never overwritten"
        );
    }
}
