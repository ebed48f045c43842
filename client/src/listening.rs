//! The line `pinpointd` prints on stdout once both ports are bound, which the tools that start
//! it (`pinpoint bench e2e`, the end-to-end tests) read to find the ports.

use std::net::SocketAddr;

/// Parses `pinpointd listening grpc=HOST:PORT http=HOST:PORT`.
pub fn parse_listening_line(line: &str) -> Option<(SocketAddr, SocketAddr)> {
    let rest = line.strip_prefix("pinpointd listening ")?;
    let mut grpc = None;
    let mut http = None;
    for part in rest.split_whitespace() {
        if let Some(a) = part.strip_prefix("grpc=") {
            grpc = a.parse().ok();
        } else if let Some(a) = part.strip_prefix("http=") {
            http = a.parse().ok();
        }
    }
    Some((grpc?, http?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_listening_line_gives_both_ports_and_nothing_else_does() {
        let (g, h) =
            parse_listening_line("pinpointd listening grpc=127.0.0.1:5 http=[::1]:6").unwrap();
        assert_eq!((g.port(), h.port()), (5, 6));
        assert!(parse_listening_line("pinpointd listening grpc=127.0.0.1:5").is_none());
        assert!(parse_listening_line("starting").is_none());
    }
}
