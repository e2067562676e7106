//! Bearer tokens: who a caller is, from `authorization: Bearer <token>` metadata.
//!
//! A server started with `--auth-token-file` knows the tokens in that file (one per line;
//! blank lines and `#` comments skipped) and refuses every call of the osteodrill service
//! without one of them (UNAUTHENTICATED). The caller's identity is the SHA-256 of its token
//! ([`Owner`]), which owns the sessions it creates. Without tokens every caller is the same
//! anonymous owner. Tokens are kept only as hashes, and never logged.

use sha2::{Digest, Sha256};
use std::collections::HashSet;
use std::io::Read;
use std::path::Path;
use tonic::{Request, Status};

use crate::sessions::Owner;

/// Shortest token accepted, characters: a guessable token is no token.
pub const MIN_TOKEN_CHARS: usize = 16;

/// Largest token file read, bytes: 16 MiB is some 200 000 tokens. The bound holds for a
/// device or a pipe too (`/dev/zero`), whose length the file system does not know.
pub const MAX_TOKEN_FILE_BYTES: u64 = 16 << 20;

#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("reading the token file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("the token file {path} is larger than {MAX_TOKEN_FILE_BYTES} bytes")]
    TooLarge { path: String },
    #[error("{path}: no tokens (one per line; blank lines and # comments are skipped)")]
    Empty { path: String },
    #[error("{path}, line {line}: a token must be at least {MIN_TOKEN_CHARS} characters of printable ASCII without spaces")]
    Weak { path: String, line: usize },
}

/// The tokens a server accepts, as hashes; `None`: no authentication.
#[derive(Debug, Clone, Default)]
pub struct Auth {
    tokens: Option<HashSet<[u8; 32]>>,
}

fn hash(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

impl Auth {
    /// No authentication: every caller is the anonymous owner.
    pub fn open() -> Self {
        Self { tokens: None }
    }

    /// The tokens of a file, one per line.
    pub fn from_file(path: &Path) -> Result<Self, AuthError> {
        let p = path.display().to_string();
        let read = |source| AuthError::Read {
            path: p.clone(),
            source,
        };
        let mut text = String::new();
        (std::fs::File::open(path).map_err(read)?)
            .take(MAX_TOKEN_FILE_BYTES + 1)
            .read_to_string(&mut text)
            .map_err(read)?;
        if text.len() as u64 > MAX_TOKEN_FILE_BYTES {
            return Err(AuthError::TooLarge { path: p });
        }
        Self::from_lines(&text, &p)
    }

    fn from_lines(text: &str, path: &str) -> Result<Self, AuthError> {
        let mut tokens = HashSet::new();
        for (i, line) in text.lines().enumerate() {
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            if t.len() < MIN_TOKEN_CHARS || !t.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(AuthError::Weak {
                    path: path.to_string(),
                    line: i + 1,
                });
            }
            tokens.insert(hash(t));
        }
        if tokens.is_empty() {
            return Err(AuthError::Empty {
                path: path.to_string(),
            });
        }
        Ok(Self {
            tokens: Some(tokens),
        })
    }

    pub fn enabled(&self) -> bool {
        self.tokens.is_some()
    }

    /// The caller of `req`, or UNAUTHENTICATED.
    pub fn owner<T>(&self, req: &Request<T>) -> Result<Owner, Status> {
        let Some(tokens) = &self.tokens else {
            return Ok(Owner::default());
        };
        let value = req.metadata().get("authorization").ok_or_else(|| Status::unauthenticated("this server wants `authorization: Bearer <token>` metadata (the Python client: token= or OSTEODRILL_TOKEN)"))?;
        let token = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .ok_or_else(|| {
                Status::unauthenticated("authorization metadata must be `Bearer <token>`")
            })?;
        let h = hash(token);
        if tokens.contains(&h) {
            Ok(Owner(h))
        } else {
            Err(Status::unauthenticated("unknown token"))
        }
    }

    /// The interceptor that puts the caller's [`Owner`] into each request's extensions.
    pub fn interceptor(self) -> impl FnMut(Request<()>) -> Result<Request<()>, Status> + Clone {
        move |mut req: Request<()>| {
            let owner = self.owner(&req)?;
            req.extensions_mut().insert(owner);
            Ok(req)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(value: Option<&str>) -> Request<()> {
        let mut r = Request::new(());
        if let Some(v) = value {
            r.metadata_mut().insert("authorization", v.parse().unwrap());
        }
        r
    }

    #[test]
    fn known_tokens_are_owners_and_everything_else_is_unauthenticated() {
        let auth = Auth::from_lines(
            "# lab tokens\nalice-0123456789abcdef\n\nbob-0123456789abcdef0\n",
            "tokens",
        )
        .unwrap();
        let alice = auth
            .owner(&with(Some("Bearer alice-0123456789abcdef")))
            .unwrap();
        let bob = auth
            .owner(&with(Some("Bearer bob-0123456789abcdef0")))
            .unwrap();
        assert_ne!(alice, bob);
        assert_eq!(alice, Owner(hash("alice-0123456789abcdef")));
        for bad in [
            None,
            Some("Bearer nobody-0123456789abcdef"),
            Some("alice-0123456789abcdef"),
            Some("Basic YWxpY2U="),
        ] {
            assert_eq!(
                auth.owner(&with(bad)).unwrap_err().code(),
                tonic::Code::Unauthenticated,
                "{bad:?}"
            );
        }
    }

    #[test]
    fn weak_or_missing_tokens_are_refused_at_start_naming_the_line() {
        assert!(matches!(
            Auth::from_lines("short\n", "f"),
            Err(AuthError::Weak { line: 1, .. })
        ));
        assert!(matches!(
            Auth::from_lines("# only a comment\n\n", "f"),
            Err(AuthError::Empty { .. })
        ));
        assert!(matches!(
            Auth::from_lines("ok-0123456789abcdef\nhas a space in it 0123\n", "f"),
            Err(AuthError::Weak { line: 2, .. })
        ));
    }

    #[test]
    fn without_tokens_everyone_is_the_anonymous_owner() {
        assert_eq!(Auth::open().owner(&with(None)).unwrap(), Owner::default());
    }
}
