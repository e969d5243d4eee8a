//! A minimal HTTP/1.1 server on loopback: GET/HEAD of the embedded files,
//! the avatar and its facts, 404 for every other path. One thread per
//! connection, `Connection: close`; no file system or network access.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::time::Duration;

use crate::error::{Error, Result};

use super::assets;
use super::source::ViewAvatar;

/// URL path of the avatar file.
pub const AVATAR_PATH: &str = "/avatar.glb";
/// URL path of the facts bodyport reports about it.
pub const FACTS_PATH: &str = "/facts.json";

/// A bound, not yet serving, listener on 127.0.0.1.
pub struct Server {
    listener: TcpListener,
    addr: SocketAddr,
}

impl Server {
    /// Bind 127.0.0.1:`port`, or a free port when `None` / 0.
    pub fn bind(port: Option<u16>) -> Result<Server> {
        let want = SocketAddr::from((Ipv4Addr::LOCALHOST, port.unwrap_or(0)));
        let listener = TcpListener::bind(want).map_err(|e| {
            Error::Usage(format!(
                "cannot listen on {want}: {e}{}",
                if port.is_some() {
                    " (pick another --port, or leave it out for a free one)"
                } else {
                    ""
                }
            ))
        })?;
        let addr = listener
            .local_addr()
            .map_err(|e| Error::Usage(format!("cannot read the bound address: {e}")))?;
        Ok(Server { listener, addr })
    }

    /// The address actually bound (always loopback).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://127.0.0.1:PORT/`.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// Serve until `stop()` returns true (polled every 50 ms) or the
    /// process ends (Ctrl-C's default action ends it at once: nothing here
    /// needs cleaning up).
    pub fn run(self, avatar: ViewAvatar, stop: &dyn Fn() -> bool) -> Result<()> {
        self.listener
            .set_nonblocking(true)
            .map_err(|e| Error::Usage(format!("cannot poll the listener: {e}")))?;
        let avatar = Arc::new(avatar);
        let port = self.addr.port();
        while !stop() {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    let a = Arc::clone(&avatar);
                    std::thread::spawn(move || {
                        let _ = handle(stream, &a, port);
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                // a connection that failed before accept (reset, out of
                // descriptors for a moment): keep serving the others
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
        Ok(())
    }
}

/// A response: status line, content type, body.
pub struct Response {
    /// e.g. 200.
    pub status: u16,
    /// `Content-Type`.
    pub mime: &'static str,
    /// Body bytes.
    pub body: Arc<[u8]>,
}

fn text(status: u16, msg: &str) -> Response {
    Response {
        status,
        mime: "text/plain; charset=utf-8",
        body: Arc::from(msg.as_bytes()),
    }
}

/// What the server answers for `method path` with `host` (the Host header).
/// Exact paths only: no decoding, no file system, so `/../x` is simply
/// unknown.
pub fn route(
    method: &str,
    path: &str,
    host: Option<&str>,
    port: u16,
    avatar: &ViewAvatar,
) -> Response {
    if method != "GET" && method != "HEAD" {
        return text(405, "only GET and HEAD\n");
    }
    // A page on another site cannot reach us through a rebound DNS name:
    // the Host must be the loopback address we printed (or localhost).
    if let Some(h) = host {
        let ok = [format!("127.0.0.1:{port}"), format!("localhost:{port}")];
        if !ok.iter().any(|o| o.eq_ignore_ascii_case(h.trim())) {
            return text(403, "bodyport view answers requests for 127.0.0.1 only\n");
        }
    }
    let path = path.split(['?', '#']).next().unwrap_or("");
    if path == AVATAR_PATH {
        return Response {
            status: 200,
            mime: avatar.mime,
            body: Arc::from(avatar.bytes.as_slice()),
        };
    }
    if path == FACTS_PATH {
        return Response {
            status: 200,
            mime: "application/json",
            body: Arc::from(avatar.facts.to_string().into_bytes()),
        };
    }
    match assets::find(path) {
        Some(a) => Response {
            status: 200,
            mime: a.mime,
            body: Arc::from(a.bytes),
        },
        None => text(404, "not found\n"),
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        _ => "Error",
    }
}

fn handle(stream: TcpStream, avatar: &ViewAvatar, port: u16) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.set_write_timeout(Some(Duration::from_secs(30)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    // request line and headers, bounded
    let mut head = Vec::new();
    let mut total = 0usize;
    loop {
        line.clear();
        let n = reader.by_ref().take(8192).read_line(&mut line)?;
        total += n;
        if n == 0 || line == "\r\n" || line == "\n" || total > 32 * 1024 {
            break;
        }
        head.push(line.trim_end().to_string());
    }
    let mut w = stream;
    let Some(first) = head.first() else {
        return Ok(());
    };
    let mut parts = first.split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let host = head[1..].iter().find_map(|h| {
        let (k, v) = h.split_once(':')?;
        k.trim().eq_ignore_ascii_case("host").then_some(v.trim())
    });
    let resp = if path.is_empty() || total > 32 * 1024 {
        text(400, "bad request\n")
    } else {
        route(method, path, host, port, avatar)
    };
    let header = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n",
        resp.status,
        reason(resp.status),
        resp.mime,
        resp.body.len()
    );
    w.write_all(header.as_bytes())?;
    if method != "HEAD" {
        w.write_all(&resp.body)?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn avatar() -> ViewAvatar {
        ViewAvatar {
            bytes: b"glTF....".to_vec(),
            mime: "model/gltf-binary",
            facts: serde_json::json!({"bytes": 8}),
        }
    }

    #[test]
    fn exact_paths_only() {
        let a = avatar();
        let get = |p: &str| route("GET", p, Some("127.0.0.1:9"), 9, &a).status;
        assert_eq!(get("/"), 200);
        assert_eq!(get("/viewer.js"), 200);
        assert_eq!(get("/avatar.glb"), 200);
        assert_eq!(get("/avatar.glb?x=1"), 200);
        assert_eq!(get("/vendor/three/build/three.module.js"), 200);
        for p in [
            "/../Cargo.toml",
            "/vendor/../viewer.js",
            "/%2e%2e/x",
            "/src/view/mod.rs",
            "//etc/passwd",
            "/index.html/",
        ] {
            assert_eq!(get(p), 404, "{p}");
        }
        assert_eq!(route("POST", "/", None, 9, &a).status, 405);
        assert_eq!(route("GET", "/", Some("evil.example:9"), 9, &a).status, 403);
        assert_eq!(route("GET", "/", Some("localhost:9"), 9, &a).status, 200);
    }
}
