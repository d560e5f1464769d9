//! Who may call a coordinator. With a token configured, every RPC of every service (Runs,
//! Members, health, reflection) must carry `authorization: Bearer TOKEN`, compared in
//! constant time, or it is UNAUTHENTICATED ([`RequireToken`]). Clients ([`ClientAuth`]) add
//! the token from `STRATA_TOKEN` (or the file `STRATA_TOKEN_FILE` names) and dial `https://`
//! URLs with TLS, trusting the CA certificate `STRATA_TLS_CA` names.

use std::path::{Path, PathBuf};
use std::time::Duration;
use tonic::metadata::AsciiMetadataValue;
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};
use tonic::{Request, Status};

/// The cluster token itself.
pub const TOKEN_ENV: &str = "STRATA_TOKEN";
/// A file holding the cluster token (read when `STRATA_TOKEN` is not set).
pub const TOKEN_FILE_ENV: &str = "STRATA_TOKEN_FILE";
/// The PEM file of the CA that signed the coordinator's certificate, for `https://` URLs.
pub const TLS_CA_ENV: &str = "STRATA_TLS_CA";
/// The name to check the coordinator's certificate against (default: the URL's host).
pub const TLS_DOMAIN_ENV: &str = "STRATA_TLS_DOMAIN";

const MAX_TOKEN_BYTES: u64 = 4096;
/// The most bytes of a CA certificate file.
const MAX_PEM_BYTES: u64 = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    #[error("token: {0}")]
    Token(String),
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// A bearer token: printable ASCII without spaces, at most 4 KiB. Never printed.
#[derive(Clone, PartialEq, Eq)]
pub struct Token {
    text: String,
    header: AsciiMetadataValue,
}

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(..)")
    }
}

impl Token {
    pub fn new(text: &str) -> Result<Self, AuthError> {
        let text = text.trim();
        let bad = |m: &str| Err(AuthError::Token(m.into()));
        if text.is_empty() {
            return bad("is empty");
        }
        if text.len() as u64 > MAX_TOKEN_BYTES {
            return bad("is longer than 4096 bytes");
        }
        if !text.bytes().all(|b| b.is_ascii_graphic()) {
            return bad("must be printable ASCII without spaces");
        }
        let header = format!("Bearer {text}")
            .parse()
            .map_err(|_| AuthError::Token("is not a valid header value".into()))?;
        Ok(Self {
            text: text.into(),
            header,
        })
    }

    /// The token in the file `path` (surrounding white space dropped).
    pub fn read(path: &Path) -> Result<Self, AuthError> {
        let text =
            strata_core::fs::read_regular_text(path, MAX_TOKEN_BYTES + 64).map_err(|source| {
                AuthError::Io {
                    path: path.display().to_string(),
                    source,
                }
            })?;
        Self::new(&text)
    }

    /// `STRATA_TOKEN`, else the file `STRATA_TOKEN_FILE` names, else none (an empty
    /// variable counts as unset).
    pub fn from_env() -> Result<Option<Self>, AuthError> {
        if let Some(token) = Self::from_file_or_env(None)? {
            return Ok(Some(token));
        }
        match std::env::var_os(TOKEN_FILE_ENV).filter(|v| !v.is_empty()) {
            Some(path) => Self::read(Path::new(&path)).map(Some),
            None => Ok(None),
        }
    }

    /// The token in `file` when one is named (a `--token-file` flag), else `STRATA_TOKEN`,
    /// else none.
    pub fn from_file_or_env(file: Option<&Path>) -> Result<Option<Self>, AuthError> {
        if let Some(file) = file {
            return Self::read(file).map(Some);
        }
        match std::env::var(TOKEN_ENV).ok().filter(|v| !v.is_empty()) {
            Some(text) => Self::new(&text)
                .map(Some)
                .map_err(|e| AuthError::Token(format!("{TOKEN_ENV}: {e}"))),
            None => Ok(None),
        }
    }

    /// Whether `presented` is this token (compared in time that depends only on lengths).
    pub fn matches(&self, presented: &str) -> bool {
        same(presented.as_bytes(), self.text.as_bytes())
    }

    /// The token, to hand to processes in [`TOKEN_ENV`].
    pub fn expose(&self) -> &str {
        &self.text
    }
}

/// Equal bytes, in time that depends only on the lengths.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The server's check: with a token, a request without `authorization: Bearer TOKEN` is
/// UNAUTHENTICATED; without one, every request passes (loopback only, see `strata up`).
#[derive(Clone, Debug, Default)]
pub struct RequireToken(pub Option<Token>);

impl Interceptor for RequireToken {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(token) = &self.0 else {
            return Ok(request);
        };
        match request.metadata().get("authorization") {
            Some(v) if same(v.as_bytes(), token.header.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("wrong bearer token")),
            None => Err(Status::unauthenticated(
                "this coordinator needs a bearer token (set STRATA_TOKEN or STRATA_TOKEN_FILE)",
            )),
        }
    }
}

/// The client's side: adds the token, if any, to every request.
#[derive(Clone, Debug, Default)]
pub struct Bearer(Option<Token>);

impl Interceptor for Bearer {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(token) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", token.header.clone());
        }
        Ok(request)
    }
}

/// A channel to a coordinator that sends the token with every call.
pub type Channel = InterceptedService<tonic::transport::Channel, Bearer>;

/// How a client reaches a coordinator: its token and, for `https://`, the CA to trust.
#[derive(Clone, Debug, Default)]
pub struct ClientAuth {
    pub token: Option<Token>,
    pub tls_ca: Option<PathBuf>,
    pub tls_domain: Option<String>,
}

impl ClientAuth {
    /// From `STRATA_TOKEN` / `STRATA_TOKEN_FILE`, `STRATA_TLS_CA` and `STRATA_TLS_DOMAIN`.
    pub fn from_env() -> Result<Self, AuthError> {
        Ok(Self {
            token: Token::from_env()?,
            tls_ca: std::env::var_os(TLS_CA_ENV).map(PathBuf::from),
            tls_domain: std::env::var(TLS_DOMAIN_ENV).ok(),
        })
    }

    /// Connect to `url` within `timeout`: INVALID_ARGUMENT for a malformed URL or TLS
    /// setting, UNAVAILABLE when it cannot be reached (or refuses the handshake).
    pub async fn connect(&self, url: &str, timeout: Duration) -> Result<Channel, Status> {
        let invalid = |m: String| Status::invalid_argument(format!("{url}: {m}"));
        let mut endpoint =
            Endpoint::from_shared(url.to_string()).map_err(|e| invalid(e.to_string()))?;
        if url.starts_with("https://") {
            let ca = self.tls_ca.as_ref().ok_or_else(|| {
                invalid(format!(
                    "an https URL needs the CA certificate to trust ({TLS_CA_ENV}=FILE or \
                     --tls-ca FILE)"
                ))
            })?;
            let pem = strata_core::fs::read_regular(ca, MAX_PEM_BYTES)
                .map_err(|e| invalid(format!("{}: {e}", ca.display())))?;
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
            if let Some(domain) = &self.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|e| invalid(e.to_string()))?;
        }
        let channel = endpoint
            .connect_timeout(timeout)
            .connect()
            .await
            .map_err(|e| Status::unavailable(format!("{url}: {e}")))?;
        Ok(InterceptedService::new(channel, Bearer(self.token.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_printable_and_bounded_and_never_shown() {
        assert!(Token::new("").is_err());
        assert!(Token::new("two words").is_err());
        assert!(Token::new("é").is_err());
        assert!(Token::new(&"a".repeat(5000)).is_err());
        let t = Token::new("  s3cret-Token_1\n").unwrap();
        assert_eq!(t.expose(), "s3cret-Token_1");
        assert_eq!(format!("{t:?}"), "Token(..)");
    }

    #[test]
    fn only_the_exact_bearer_header_passes() {
        let mut check = RequireToken(Some(Token::new("abc").unwrap()));
        let with = |value: Option<&str>| {
            let mut r = Request::new(());
            if let Some(v) = value {
                r.metadata_mut().insert("authorization", v.parse().unwrap());
            }
            r
        };
        assert!(check.call(with(Some("Bearer abc"))).is_ok());
        for wrong in [None, Some("Bearer abd"), Some("Bearer abcd"), Some("abc")] {
            let e = check.call(with(wrong)).unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unauthenticated, "{wrong:?}");
        }
        assert!(RequireToken(None).call(with(None)).is_ok());
        let mut bearer = Bearer(Some(Token::new("abc").unwrap()));
        let sent = bearer.call(Request::new(())).unwrap();
        assert!(check.call(sent).is_ok());
    }
}
