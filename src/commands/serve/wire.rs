//! HTTP/1.1 on one connection, with std only: one request read whole (head
//! and body, `Content-Length` or chunked, `Expect: 100-continue` honoured)
//! before a deadline, one response written, then the connection is closed
//! (`Connection: close`). A client that stalls costs its own connection
//! thread until the deadline, nothing else.

use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::time::{Duration, Instant};

/// The longest request head (request line and headers) read.
const MAX_HEAD_BYTES: usize = 64 << 10;

/// A request, read whole.
#[derive(Debug)]
pub struct HttpRequest {
    /// `GET`, `POST`, ...
    pub method: String,
    /// The path, without the query string.
    pub path: String,
    /// The body (empty without one).
    pub body: Vec<u8>,
}

/// Why no request came.
#[derive(Debug)]
pub enum ReadError {
    /// The connection closed, or failed, before a whole request: nobody to answer.
    Closed,
    /// The deadline passed before the request was whole.
    Timeout,
    /// Not an HTTP/1.x request; the message says why.
    Malformed(String),
    /// The head or the body is over its limit (the body's length, or `None`: the head).
    TooLarge(Option<usize>),
}

/// A connection's reader: buffered, every read bounded by the deadline.
struct Conn<'a> {
    stream: &'a TcpStream,
    deadline: Instant,
    buf: Vec<u8>,
    pos: usize,
}

impl Conn<'_> {
    /// Reads more bytes into the buffer.
    fn fill(&mut self) -> Result<(), ReadError> {
        let left = self.deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(ReadError::Timeout);
        }
        self.stream
            .set_read_timeout(Some(left))
            .map_err(|_| ReadError::Closed)?;
        let mut chunk = [0u8; 16 << 10];
        loop {
            return match self.stream.read(&mut chunk) {
                Ok(0) => Err(ReadError::Closed),
                Ok(n) => {
                    self.buf.extend_from_slice(&chunk[..n]);
                    Ok(())
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    Err(ReadError::Timeout)
                }
                Err(_) => Err(ReadError::Closed),
            };
        }
    }

    /// The next line (without its CRLF), at most `max` bytes.
    fn line(&mut self, max: usize) -> Result<Vec<u8>, ReadError> {
        loop {
            if let Some(i) = self.buf[self.pos..].windows(2).position(|w| w == b"\r\n") {
                let line = self.buf[self.pos..self.pos + i].to_vec();
                self.pos += i + 2;
                return Ok(line);
            }
            if self.buf.len() - self.pos > max {
                return Err(ReadError::Malformed("a chunk line is too long".into()));
            }
            self.fill()?;
        }
    }

    /// The next `n` bytes.
    fn take(&mut self, n: usize) -> Result<&[u8], ReadError> {
        while self.buf.len() - self.pos < n {
            self.fill()?;
        }
        let s = self.pos;
        self.pos += n;
        Ok(&self.buf[s..s + n])
    }
}

/// The value of header `name` in `headers` (lower-case names), if given.
fn header<'h>(headers: &'h [(String, String)], name: &str) -> Option<&'h str> {
    headers
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_str())
}

/// A request head: the method, the path and the headers (names in lower case).
struct Head {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
}

/// Parses the head `text`.
fn parse_head(text: &[u8]) -> Result<Head, ReadError> {
    let bad = |m: &str| ReadError::Malformed(m.to_string());
    let text = std::str::from_utf8(text).map_err(|_| bad("the request head is not UTF-8"))?;
    let mut lines = text.split("\r\n");
    let first = lines.next().unwrap_or("");
    let mut parts = first.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("not an HTTP request line (METHOD PATH HTTP/1.1)"));
    };
    if !version.starts_with("HTTP/1.") || method.is_empty() || !target.starts_with('/') {
        return Err(bad("not an HTTP/1.x request line (METHOD /PATH HTTP/1.1)"));
    }
    let mut headers = Vec::new();
    for l in lines {
        let Some((name, value)) = l.split_once(':') else {
            return Err(bad("a header line without `:`"));
        };
        headers.push((name.trim().to_ascii_lowercase(), value.trim().to_string()));
    }
    let path = target.split('?').next().unwrap_or("").to_string();
    Ok(Head {
        method: method.to_string(),
        path,
        headers,
    })
}

/// Reads one request from `stream`, whole, before `deadline`; a body over
/// `limit` bytes is not read.
pub fn read_request(
    stream: &TcpStream,
    deadline: Instant,
    limit: usize,
) -> Result<HttpRequest, ReadError> {
    let mut c = Conn {
        stream,
        deadline,
        buf: Vec::new(),
        pos: 0,
    };
    let head_end = loop {
        let from = c.buf.len().saturating_sub(3);
        c.fill()?;
        if let Some(i) = c.buf[from..].windows(4).position(|w| w == b"\r\n\r\n") {
            break from + i;
        }
        if c.buf.len() > MAX_HEAD_BYTES {
            return Err(ReadError::TooLarge(None));
        }
    };
    let Head {
        method,
        path,
        headers,
    } = parse_head(&c.buf[..head_end])?;
    c.pos = head_end + 4;
    let chunked = match header(&headers, "transfer-encoding") {
        None => false,
        Some(te) if te.eq_ignore_ascii_case("chunked") => true,
        Some(te) => {
            return Err(ReadError::Malformed(format!(
                "Transfer-Encoding {te:?} is not supported (send Content-Length, or chunked)"
            )))
        }
    };
    let length =
        match header(&headers, "content-length") {
            Some(v) => Some(v.parse::<usize>().map_err(|_| {
                ReadError::Malformed(format!("Content-Length {v:?} is not a number"))
            })?),
            None => None,
        };
    if let Some(n) = length.filter(|&n| n > limit) {
        return Err(ReadError::TooLarge(Some(n)));
    }
    if header(&headers, "expect").is_some_and(|e| e.eq_ignore_ascii_case("100-continue"))
        && (chunked || length.is_some_and(|n| n > 0))
    {
        // The client waits for this before it sends the body.
        if write_all_until(stream, b"HTTP/1.1 100 Continue\r\n\r\n", deadline).is_err() {
            return Err(ReadError::Closed);
        }
    }
    let mut body = Vec::new();
    if chunked {
        loop {
            let line = c.line(1024)?;
            let line = String::from_utf8_lossy(&line);
            let size = line.split(';').next().unwrap_or("").trim();
            let n = usize::from_str_radix(size, 16)
                .map_err(|_| ReadError::Malformed(format!("bad chunk size {size:?}")))?;
            if n == 0 {
                // Trailers, up to the empty line.
                while !c.line(MAX_HEAD_BYTES)?.is_empty() {}
                break;
            }
            if body.len() + n > limit {
                return Err(ReadError::TooLarge(Some(body.len() + n)));
            }
            body.extend_from_slice(c.take(n)?);
            if !c.take(2)?.eq(b"\r\n") {
                return Err(ReadError::Malformed("a chunk does not end in CRLF".into()));
            }
        }
    } else if let Some(n) = length {
        // The body stays in the buffer it was read into (no second copy).
        c.buf.reserve((c.pos + n).saturating_sub(c.buf.len()));
        c.take(n)?;
        body = std::mem::take(&mut c.buf);
        body.truncate(c.pos);
        body.drain(..c.pos - n);
    }
    Ok(HttpRequest { method, path, body })
}

/// Writes all of `bytes` before `deadline`.
fn write_all_until(mut stream: &TcpStream, bytes: &[u8], deadline: Instant) -> io::Result<()> {
    let left = deadline.saturating_duration_since(Instant::now());
    stream.set_write_timeout(Some(left.max(Duration::from_millis(10))))?;
    stream.write_all(bytes)?;
    stream.flush()
}

/// The reason phrase of `status`.
fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        413 => "Payload Too Large",
        422 => "Unprocessable Entity",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        _ => "",
    }
}

/// Writes the response `status` with the JSON `body` and the `extra`
/// headers within `timeout`, then closes the writing side. With `drain`, the
/// rest of what the client sends is read and dropped until it closes (at
/// most until `drain`), so that it can read the answer: a socket closed with
/// unread data resets the connection.
pub fn respond(
    stream: &TcpStream,
    status: u16,
    extra: &[(&str, &str)],
    body: &str,
    timeout: Duration,
    drain: Option<Instant>,
) -> io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {status} {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n",
        reason(status),
        body.len()
    );
    for (name, value) in extra {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    head.push_str("\r\n");
    let until = Instant::now() + timeout;
    write_all_until(stream, head.as_bytes(), until)?;
    write_all_until(stream, body.as_bytes(), until)?;
    stream.shutdown(Shutdown::Write)?;
    if let Some(until) = drain {
        let mut sink = [0u8; 16 << 10];
        let mut s = stream;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() || s.set_read_timeout(Some(left)).is_err() {
                break;
            }
            match s.read(&mut sink) {
                Ok(0) => break,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => break,
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heads_parse_with_lower_case_names_and_no_query() {
        let h = parse_head(b"POST /predict?x=1 HTTP/1.1\r\nContent-Length: 5\r\nHost: a").unwrap();
        assert_eq!((h.method.as_str(), h.path.as_str()), ("POST", "/predict"));
        assert_eq!(header(&h.headers, "content-length"), Some("5"));
        assert!(parse_head(b"hello").is_err());
        assert!(parse_head(b"GET / HTTP/2\r\n").is_err());
    }

    /// `raw` sent to a fresh loopback connection, read by `read_request`.
    fn read_raw(raw: &'static [u8], limit: usize) -> Result<HttpRequest, ReadError> {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let client = std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.write_all(raw).unwrap();
            // Held open (a stalled client) until the server side is done.
            let mut sink = Vec::new();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let _ = s.read_to_end(&mut sink);
            sink
        });
        let (server, _) = listener.accept().unwrap();
        let r = read_request(&server, Instant::now() + Duration::from_millis(500), limit);
        drop(server);
        let sent_back = client.join().unwrap();
        if raw
            .windows(12)
            .any(|w| w.eq_ignore_ascii_case(b"100-continue"))
        {
            assert!(sent_back.starts_with(b"HTTP/1.1 100 Continue"));
        }
        r
    }

    #[test]
    fn bodies_by_length_or_chunks_and_the_limits() {
        let r = read_raw(b"POST /p HTTP/1.1\r\nContent-Length: 5\r\n\r\nhello", 10).unwrap();
        assert_eq!(r.body, b"hello");
        let r = read_raw(
            b"POST /p HTTP/1.1\r\nTransfer-Encoding: chunked\r\nExpect: 100-continue\r\n\r\n3\r\nhel\r\n2;x=1\r\nlo\r\n0\r\n\r\n",
            10,
        )
        .unwrap();
        assert_eq!(r.body, b"hello");
        assert!(matches!(
            read_raw(b"POST /p HTTP/1.1\r\nContent-Length: 50\r\n\r\nhello", 10),
            Err(ReadError::TooLarge(Some(50)))
        ));
        assert!(matches!(
            read_raw(b"POST /p HTTP/1.1\r\nContent-Length: 9\r\n\r\nhello", 10),
            Err(ReadError::Timeout)
        ));
        assert!(matches!(
            read_raw(b"GET /p HTTP/1.1\r\nHost", 10),
            Err(ReadError::Timeout)
        ));
        assert!(matches!(
            read_raw(b"POST /p HTTP/1.1\r\nTransfer-Encoding: gzip\r\n\r\n", 10),
            Err(ReadError::Malformed(_))
        ));
    }
}
