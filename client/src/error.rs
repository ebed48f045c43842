//! Client errors.

/// What went wrong talking to pinpointd.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("invalid server URL {url:?}: {detail}")]
    BadUrl { url: String, detail: String },
    #[error("cannot reach pinpointd at {url}: {detail} (is it running? see --server)")]
    Connect { url: String, detail: String },
    #[error("{}: {}", describe(.0.code()), .0.message())]
    Rpc(#[from] tonic::Status),
}

fn describe(code: tonic::Code) -> &'static str {
    match code {
        tonic::Code::Unavailable => "unavailable",
        tonic::Code::InvalidArgument => "rejected",
        tonic::Code::NotFound => "not found",
        tonic::Code::DeadlineExceeded => "timed out",
        _ => "request failed",
    }
}
