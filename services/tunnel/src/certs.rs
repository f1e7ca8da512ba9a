//! The lab's certificates for the tunnel's mutual TLS (`tunnel certs`): an authority of the
//! lab's own, the robot's certificate and the remote host's, signed by it, into the tunnel
//! file's `[tls]` folder. The remote host's names its addresses in `robot.connect` (what the
//! robot checks when it connects) and its `remote.name` (what the robot's access control
//! takes it by). Keys are written owner-only; nothing is overwritten.

use std::io::Write as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, anyhow};
use cores::tunnel::{ROBOT_CERTIFICATE_NAME, TunnelConfig};
use exit_status::OrBadInput as _;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// A certificate's parameters: its common name, the names it holds.
fn params(name: &str, alt_names: Vec<String>) -> anyhow::Result<CertificateParams> {
    let mut p = CertificateParams::new(alt_names).map_err(|e| anyhow!("`{name}`: {e}"))?;
    p.distinguished_name.push(DnType::CommonName, name);
    Ok(p)
}

fn write(path: &Path, text: &str, mode: u32) -> anyhow::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("{}: not written", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| path.display().to_string())
}

/// Makes the authority and the two hosts' certificates; the files it wrote.
///
/// # Errors
/// The tunnel file has no `[tls]` folder, a file is there already (nothing is overwritten), a
/// name cannot be in a certificate, or a file cannot be written.
pub fn make(config: &TunnelConfig) -> anyhow::Result<Vec<PathBuf>> {
    let (Some(robot), Some(remote)) = (
        config.tls_files(ROBOT_CERTIFICATE_NAME),
        config.tls_files(&config.remote_name),
    ) else {
        return Err(anyhow!(
            "the tunnel file has no [tls] folder: name one (e.g. folder = \"certs\")"
        ))
        .bad_input();
    };
    let files = [
        &robot.authority,
        &robot.authority_key,
        &robot.certificate,
        &robot.key,
        &remote.certificate,
        &remote.key,
    ];
    if let Some(there) = files.iter().find(|f| f.exists()) {
        return Err(anyhow!(
            "{} is there already: nothing was written (remove the folder's files to make new ones)",
            there.display()
        ))
        .bad_input();
    }
    if let Some(folder) = robot.authority.parent() {
        std::os::unix::fs::DirBuilderExt::mode(std::fs::DirBuilder::new().recursive(true), 0o700)
            .create(folder)
            .with_context(|| format!("{}: the certificates' folder", folder.display()))?;
    }
    let mut ca = params("anthrob tunnel authority", Vec::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    write(&robot.authority, &ca_cert.pem(), 0o644)?;
    write(&robot.authority_key, &ca_key.serialize_pem(), 0o600)?;
    let issuer = Issuer::new(ca, ca_key);
    for (files, name, alt_names) in [
        (
            &robot,
            ROBOT_CERTIFICATE_NAME,
            vec![ROBOT_CERTIFICATE_NAME.to_owned()],
        ),
        (
            &remote,
            config.remote_name.as_str(),
            config.remote_certificate_names(),
        ),
    ] {
        let mut p = params(name, alt_names)?;
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        p.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &issuer)?;
        write(&files.certificate, &cert.pem(), 0o644)?;
        write(&files.key, &key.serialize_pem(), 0o600)?;
    }
    Ok(files.into_iter().cloned().collect())
}
