//! One tower layer over every service: the statuses tonic itself produces, before a handler
//! runs, get the codes and messages the service's own errors have, and no status leaves the
//! server larger than a few kilobytes.
//!
//! - A request above `max_request_bytes` (tonic's `max_decoding_message_size` is set to the
//!   limit, so the encoded size is checked before anything is decoded) answers
//!   RESOURCE_EXHAUSTED naming `max_request_bytes`, not tonic's OUT_OF_RANGE.
//! - A body that is not protobuf (random bytes, a wrong wire type, a length prefix past the
//!   end) answers INVALID_ARGUMENT, not tonic's INTERNAL.
//! - `grpc-message` is cut to [`MAX_MESSAGE_BYTES`] and `grpc-status-details-bin` dropped
//!   past [`MAX_DETAILS_BYTES`]: a backstop behind the truncation in `error`.
//!
//! The status is in the response headers (a trailers-only response: a unary call refused
//! before its handler) or in the trailers (a stream that fails while reading its requests);
//! both are rewritten.
//!
//! The layer also tells the connection ([`Activity`]) when a call begins and when its
//! response ends, for the idle-connection timeout (`connections`).

use bytes::Bytes;
use http::{HeaderMap, HeaderValue};
use http_body::{Body, Frame};
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use crate::connections::{Activity, CallGuard};

/// Largest `grpc-message` sent, bytes.
pub const MAX_MESSAGE_BYTES: usize = 2048;
/// Largest `grpc-status-details-bin` sent, bytes (base64 of the encoded details).
pub const MAX_DETAILS_BYTES: usize = 4096;

/// The layer; `max_request_bytes` is quoted in the RESOURCE_EXHAUSTED message.
#[derive(Debug, Clone, Copy)]
pub struct WireStatusLayer {
    pub max_request_bytes: usize,
}

impl<S> tower_layer::Layer<S> for WireStatusLayer {
    type Service = WireStatus<S>;
    fn layer(&self, inner: S) -> WireStatus<S> {
        WireStatus {
            inner,
            max_request_bytes: self.max_request_bytes,
        }
    }
}

#[derive(Debug, Clone)]
pub struct WireStatus<S> {
    inner: S,
    max_request_bytes: usize,
}

/// The code and message a status of tonic's becomes, if it is one of tonic's.
fn rewrite(code: i32, message: &str, max_request_bytes: usize) -> Option<(i32, String)> {
    const INVALID_ARGUMENT: i32 = tonic::Code::InvalidArgument as i32;
    const RESOURCE_EXHAUSTED: i32 = tonic::Code::ResourceExhausted as i32;
    const OUT_OF_RANGE: i32 = tonic::Code::OutOfRange as i32;
    const INTERNAL: i32 = tonic::Code::Internal as i32;
    match code {
        OUT_OF_RANGE if message.starts_with("Error, decoded message length too large") => {
            // "...: found N bytes, the limit is: L bytes"
            let found = message
                .split("found ")
                .nth(1)
                .and_then(|s| s.split(' ').next())
                .unwrap_or("?");
            Some((RESOURCE_EXHAUSTED, format!("max_request_bytes: the request is {found} bytes, the limit is {max_request_bytes}")))
        }
        // tonic-prost's decode errors and tonic's framing errors; the service's own INTERNAL
        // messages start with "internal error".
        INTERNAL if !message.starts_with("internal error") => Some((
            INVALID_ARGUMENT,
            format!(
                "request: not a valid protobuf message for this method ({})",
                truncate(message, 200)
            ),
        )),
        _ => None,
    }
}

/// `s` cut to at most `max` bytes (the "…" included) at a character boundary.
pub fn truncate(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    osteodrill_sim::error::cut(s, max.saturating_sub('…'.len_utf8()))
}

/// Rewrites the status in `headers` (response headers or trailers), if any.
fn fix(headers: &mut HeaderMap, max_request_bytes: usize) {
    let Some(code) = headers
        .get("grpc-status")
        .and_then(|v| v.to_str().ok())
        .and_then(|s| s.parse::<i32>().ok())
    else {
        return;
    };
    let message = headers
        .get("grpc-message")
        .map(|v| percent_decode(v.as_bytes()))
        .unwrap_or_default();
    let (code, message, replaced) = match rewrite(code, &message, max_request_bytes) {
        Some((c, m)) => (c, m, true),
        None => (code, message, false),
    };
    if replaced {
        headers.insert("grpc-status", HeaderValue::from(code));
        headers.remove("grpc-status-details-bin");
    }
    if replaced
        || headers
            .get("grpc-message")
            .is_some_and(|v| v.len() > MAX_MESSAGE_BYTES)
    {
        let encoded = percent_encode(&truncate(&message, MAX_MESSAGE_BYTES / 3));
        headers.insert(
            "grpc-message",
            HeaderValue::from_str(&encoded).expect("percent-encoded text is a valid header value"),
        );
    }
    if headers
        .get("grpc-status-details-bin")
        .is_some_and(|v| v.len() > MAX_DETAILS_BYTES)
    {
        headers.remove("grpc-status-details-bin");
    }
}

/// gRPC's percent-encoding of `grpc-message`: printable ASCII except '%' as is, all else %XX.
fn percent_encode(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if (0x20..=0x7e).contains(&b) && b != b'%' {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

fn percent_decode(b: &[u8]) -> String {
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let Ok(v) =
                u8::from_str_radix(std::str::from_utf8(&b[i + 1..i + 3]).unwrap_or("zz"), 16)
            {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

impl<S, ReqBody> tower_service::Service<http::Request<ReqBody>> for WireStatus<S>
where
    S: tower_service::Service<http::Request<ReqBody>, Response = http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<ReqBody>) -> Self::Future {
        req.extensions_mut()
            .insert(CallStart(std::time::Instant::now()));
        let max = self.max_request_bytes;
        let ext = req.extensions();
        let activity = ext.get::<Activity>().or_else(|| {
            ext.get::<tonic::transport::server::TlsConnectInfo<Activity>>()
                .map(|t| t.get_ref())
        });
        let call = activity.map(Activity::begin);
        let fut = self.inner.call(req);
        Box::pin(async move {
            let resp = fut.await?;
            let (mut parts, body) = resp.into_parts();
            fix(&mut parts.headers, max);
            Ok(http::Response::from_parts(
                parts,
                tonic::body::Body::new(Trailers {
                    inner: body,
                    max,
                    _call: call,
                }),
            ))
        })
    }
}

/// When a call reached the server (put into its extensions first thing): its deadline
/// counts from here (`service::deadline`).
#[derive(Debug, Clone, Copy)]
pub struct CallStart(pub std::time::Instant);

pin_project_lite::pin_project! {
    /// A response body whose trailers get [`fix`]ed; the call is in progress until it is dropped.
    struct Trailers {
        #[pin]
        inner: tonic::body::Body,
        max: usize,
        _call: Option<CallGuard>,
    }
}

impl Body for Trailers {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, tonic::Status>>> {
        let this = self.project();
        let max = *this.max;
        this.inner.poll_frame(cx).map(|f| {
            f.map(|r| {
                r.map(|frame| match frame.into_trailers() {
                    Ok(mut trailers) => {
                        fix(&mut trailers, max);
                        Frame::trailers(trailers)
                    }
                    Err(frame) => frame,
                })
            })
        })
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tonics_size_refusal_becomes_resource_exhausted_naming_the_limit() {
        let (code, msg) = rewrite(11, "Error, decoded message length too large: found 4194305 bytes, the limit is: 4194304 bytes", 4194304).unwrap();
        assert_eq!(code, 8);
        assert_eq!(
            msg,
            "max_request_bytes: the request is 4194305 bytes, the limit is 4194304"
        );
    }

    #[test]
    fn decode_failures_become_invalid_argument_and_the_services_internal_errors_stay() {
        assert_eq!(
            rewrite(
                13,
                "failed to decode Protobuf message: invalid wire type",
                10
            )
            .unwrap()
            .0,
            3
        );
        assert_eq!(
            rewrite(13, "internal error: the simulation worker failed", 10),
            None
        );
        assert_eq!(rewrite(5, "session not found", 10), None);
    }

    #[test]
    fn long_messages_are_cut_and_round_trip_through_percent_encoding() {
        let mut h = HeaderMap::new();
        h.insert("grpc-status", HeaderValue::from(3));
        h.insert(
            "grpc-message",
            HeaderValue::from_str(&"é".repeat(5000).replace('é', "%C3%A9")).unwrap(),
        );
        fix(&mut h, 10);
        let m = h.get("grpc-message").unwrap();
        assert!(m.len() <= MAX_MESSAGE_BYTES, "{}", m.len());
        let decoded = percent_decode(m.as_bytes());
        assert!(
            decoded.ends_with('…') && decoded.starts_with("éé"),
            "{decoded:.20}"
        );
        assert_eq!(truncate("abc", 10), "abc");
        assert_eq!(truncate("abcdefgh", 5), "ab…");
    }
}
