//! Snapshot envelopes: a batch's state (the bytes of `osteodrill_sim::Batch::snapshot`)
//! wrapped with what it takes to load it safely in another session or server process.
//!
//! Layout, little-endian:
//!
//! | bytes | what |
//! |---|---|
//! | 8 | magic `ODSNAP\r\n` |
//! | 4 | format version ([`FORMAT`]) |
//! | 4 | header length h |
//! | h | [`Header`], JSON: task and its version, server version, autoreset mode, configuration, envs |
//! | 8 | payload length p |
//! | p | the batch's state |
//! | 32 | HMAC-SHA256 of everything before it, keyed by the server's [`SnapshotKey`] |
//!
//! The MAC is keyed, not a bare checksum, so that a client cannot make a snapshot; it also
//! catches damage. The header is read before the MAC is checked only to say what a snapshot
//! from another version is; nothing in it is used then.
//!
//! A sealed state is not trusted whole: whoever holds the key (every embedded server of a
//! user shares one, every server of a cluster started with one `--snapshot-key-file`) can
//! seal any bytes. Past the MAC, `osteodrill_sim::Batch::restore` checks every env's state as
//! strictly as a configuration (what the configuration and the episode's draws fix must be
//! theirs, the rest where the physics can take it, every value finite), and the session is
//! built from the header's configuration, which the payload's envs must have been built from.

use hmac::{Hmac, Mac};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::ServiceError;

const MAGIC: &[u8; 8] = b"ODSNAP\r\n";
/// The envelope's format version. 2: an env's state holds its bone's cursors and not its
/// generator's stream, and no rig constants (rebuilt from the physics).
pub const FORMAT: u32 = 2;
const MAC_LEN: usize = 32;

/// What a snapshot is a state of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub task: String,
    pub task_version: u32,
    pub server_version: String,
    /// `next_step`, `same_step` or `disabled`.
    pub autoreset_mode: String,
    /// The session's effective configuration (every table, defaults filled in).
    pub config_toml: String,
    pub num_envs: u32,
}

/// The key snapshots are sealed with: the SHA-256 of a key file's bytes, or 32 random bytes
/// drawn when the server starts (then only its own snapshots load into it).
#[derive(Clone)]
pub struct SnapshotKey([u8; 32]);

impl std::fmt::Debug for SnapshotKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SnapshotKey(..)")
    }
}

impl SnapshotKey {
    pub fn random() -> Self {
        Self(rand::random())
    }

    /// The key of a file's bytes (at least 16 of them).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() < 16 {
            return Err(format!(
                "a snapshot key needs at least 16 bytes, the file has {}",
                bytes.len()
            ));
        }
        Ok(Self(Sha256::digest(bytes).into()))
    }

    fn mac(&self, data: &[u8]) -> [u8; MAC_LEN] {
        let mut mac = <Hmac<Sha256>>::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(data);
        mac.finalize().into_bytes().into()
    }
}

fn bad(reason: impl Into<String>) -> ServiceError {
    ServiceError::invalid("state", reason)
}

/// The envelope of `payload`.
pub fn seal(key: &SnapshotKey, header: &Header, payload: &[u8]) -> Vec<u8> {
    let head = serde_json::to_vec(header).expect("a header serialises");
    let mut out = Vec::with_capacity(MAGIC.len() + 16 + head.len() + payload.len() + MAC_LEN);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT.to_le_bytes());
    out.extend_from_slice(&(head.len() as u32).to_le_bytes());
    out.extend_from_slice(&head);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(payload);
    let mac = key.mac(&out);
    out.extend_from_slice(&mac);
    out
}

/// Splits `n` bytes off the front of `rest`, or says the snapshot is cut short.
fn take<'a>(rest: &mut &'a [u8], n: usize, what: &str) -> Result<&'a [u8], ServiceError> {
    if rest.len() < n {
        return Err(bad(format!(
            "cut short: {what} needs {n} bytes, {} remain",
            rest.len()
        )));
    }
    let (head, tail) = rest.split_at(n);
    *rest = tail;
    Ok(head)
}

/// The header and payload of a sealed snapshot, checked: magic, format, this server's
/// version and task versions, every length, and the MAC.
pub fn open<'a>(key: &SnapshotKey, state: &'a [u8]) -> Result<(Header, &'a [u8]), ServiceError> {
    let mut rest = state;
    if take(&mut rest, MAGIC.len(), "the magic").ok() != Some(&MAGIC[..]) {
        return Err(bad("not an osteodrill snapshot (no ODSNAP magic)"));
    }
    let format = u32::from_le_bytes(
        take(&mut rest, 4, "the format")?
            .try_into()
            .expect("4 bytes"),
    );
    if format != FORMAT {
        return Err(bad(format!(
            "snapshot format {format}; this server reads format {FORMAT}"
        )));
    }
    let h = u32::from_le_bytes(
        take(&mut rest, 4, "the header's length")?
            .try_into()
            .expect("4 bytes"),
    ) as usize;
    let header: Header = serde_json::from_slice(take(&mut rest, h, "the header")?)
        .map_err(|e| bad(format!("its header is not readable: {e}")))?;
    let server = env!("CARGO_PKG_VERSION");
    if header.server_version != server {
        return Err(bad(format!(
            "made by osteodrill-server {}; this server is {server} (a snapshot loads into the version that made it)",
            crate::wire_status::truncate(&header.server_version, 32)
        )));
    }
    let p = u64::from_le_bytes(
        take(&mut rest, 8, "the payload's length")?
            .try_into()
            .expect("8 bytes"),
    );
    let payload = take(
        &mut rest,
        usize::try_from(p).unwrap_or(usize::MAX),
        "the payload",
    )?;
    let signed = state.len() - rest.len();
    let mac = take(&mut rest, MAC_LEN, "the checksum")?;
    if !rest.is_empty() {
        return Err(bad(format!("{} bytes after its end", rest.len())));
    }
    // Compared in constant time, as Mac::verify_slice does.
    let mut check = <Hmac<Sha256>>::new_from_slice(&key.0).expect("HMAC takes any key length");
    check.update(&state[..signed]);
    if check.verify_slice(mac).is_err() {
        return Err(bad(
            "its checksum does not match: damaged, or made by a server with another snapshot key (serve --snapshot-key-file)",
        ));
    }
    Ok((header, payload))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            task: "FeedControl".into(),
            task_version: 2,
            server_version: env!("CARGO_PKG_VERSION").into(),
            autoreset_mode: "next_step".into(),
            config_toml: "[timing]\n".into(),
            num_envs: 3,
        }
    }

    fn reason(e: ServiceError) -> String {
        match e {
            ServiceError::InvalidArgument { field, reason } => {
                assert_eq!(field, "state");
                reason
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_sealed_snapshot_opens_with_its_key_only() {
        let key = SnapshotKey::random();
        let sealed = seal(&key, &header(), b"payload");
        let (h, p) = open(&key, &sealed).unwrap();
        assert_eq!((h, p), (header(), &b"payload"[..]));
        assert!(reason(open(&SnapshotKey::random(), &sealed).unwrap_err())
            .contains("another snapshot key"));
        let same = SnapshotKey::from_bytes(b"sixteen bytes at least").unwrap();
        let again = SnapshotKey::from_bytes(b"sixteen bytes at least").unwrap();
        assert!(open(&again, &seal(&same, &header(), b"x")).is_ok());
        assert!(SnapshotKey::from_bytes(b"short").is_err());
    }

    #[test]
    fn damage_anywhere_is_refused_naming_what_is_wrong() {
        let key = SnapshotKey::random();
        let sealed = seal(&key, &header(), &[7; 100]);
        for i in (0..sealed.len()).step_by(7) {
            let mut broken = sealed.clone();
            broken[i] ^= 0x40;
            assert!(open(&key, &broken).is_err(), "byte {i} flipped");
        }
        for n in [0, 5, 12, 20, sealed.len() - 1] {
            let why = reason(open(&key, &sealed[..n]).unwrap_err());
            assert!(
                why.contains("cut short") || why.contains("magic") || why.contains("checksum"),
                "{n}: {why}"
            );
        }
        let mut long = sealed.clone();
        long.extend_from_slice(b"tail");
        assert!(reason(open(&key, &long).unwrap_err()).contains("4 bytes after its end"));
        assert!(reason(open(&key, b"garbage garbage garbage").unwrap_err()).contains("magic"));
        let mut other = header();
        other.server_version = "0.1.0".into();
        assert!(reason(open(&key, &seal(&key, &other, b"")).unwrap_err())
            .contains("made by osteodrill-server 0.1.0"));
        let mut format = sealed.clone();
        format[8] = 9;
        assert!(reason(open(&key, &format).unwrap_err()).contains("snapshot format 9"));
    }
}
