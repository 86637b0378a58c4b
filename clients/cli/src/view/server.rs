//! The WebSocket side: the accept thread and one thread per client connection.
//!
//! Each connection thread owns its socket: it negotiates `foxglove.websocket.v1` in the
//! handshake (tungstenite), sends `serverInfo` and the current `advertise`, then alternates
//! between reading the client's operations (non-blocking) and sending what its queue in the
//! [`Hub`] holds. Message Data frames are written straight from the shared encoded message
//! ([`protocol::write_message_data`]), so a frame is never copied per client. A client that
//! reads slowly only blocks its own thread; the hub drops and counts what does not fit its
//! queue. A client that accepts no byte for [`STALL_TIMEOUT`] is disconnected.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::http::{HeaderValue, StatusCode};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use super::hub::{Client, Hub, Outgoing};
use super::protocol::{self, ClientOp, StatusLevel};

/// A client that takes no byte for this long is disconnected.
pub const STALL_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a connection thread waits for its queue before it looks at the socket again.
const POLL: Duration = Duration::from_millis(10);

/// Messages sent between two looks at the client's operations.
const BURST: usize = 64;

/// The handshake must be done within this.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// What the server says about itself in `serverInfo`.
#[derive(Debug, Clone)]
pub struct ServerMeta {
    /// `serverInfo.name`.
    pub name: String,
    /// `serverInfo.sessionId`.
    pub session_id: String,
    /// `serverInfo.metadata`.
    pub metadata: Vec<(&'static str, String)>,
    /// Where the `client_closed` lines go.
    pub reporter: Arc<super::Reporter>,
}

/// The running server: the accept thread and the connection threads.
#[derive(Debug)]
pub struct Server {
    accept: Option<JoinHandle<()>>,
    connections: Arc<Mutex<Vec<Connection>>>,
    stop: Arc<AtomicBool>,
}

#[derive(Debug)]
struct Connection {
    stream: TcpStream,
    thread: JoinHandle<()>,
}

impl Server {
    /// Starts accepting on `listener`.
    ///
    /// # Errors
    /// The listener cannot be made non-blocking, or the thread cannot start.
    pub fn start(
        listener: TcpListener,
        hub: Arc<Hub>,
        meta: ServerMeta,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Server> {
        listener.set_nonblocking(true)?;
        let connections: Arc<Mutex<Vec<Connection>>> = Arc::new(Mutex::new(Vec::new()));
        let accept = {
            let connections = Arc::clone(&connections);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("view-accept".into())
                .spawn(move || accept_loop(&listener, &hub, &meta, &stop, &connections))?
        };
        Ok(Server {
            accept: Some(accept),
            connections,
            stop,
        })
    }

    /// Stops: connection threads send a close frame and end; sockets still blocked on a stalled
    /// client after a short grace period are shut down.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
        let connections = std::mem::take(
            &mut *self
                .connections
                .lock()
                .unwrap_or_else(PoisonError::into_inner),
        );
        let deadline = std::time::Instant::now() + Duration::from_millis(500);
        for c in &connections {
            while !c.thread.is_finished() && std::time::Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            if !c.thread.is_finished() {
                let _ = c.stream.shutdown(std::net::Shutdown::Both);
            }
        }
        for c in connections {
            let _ = c.thread.join();
        }
    }
}

fn accept_loop(
    listener: &TcpListener,
    hub: &Arc<Hub>,
    meta: &ServerMeta,
    stop: &Arc<AtomicBool>,
    connections: &Mutex<Vec<Connection>>,
) {
    let mut n = 0u64;
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, addr)) => {
                n += 1;
                let Ok(handle) = stream.try_clone() else {
                    tracing::warn!(%addr, "cannot clone the client socket; refused");
                    continue;
                };
                let (hub, meta, stop) = (Arc::clone(hub), meta.clone(), Arc::clone(stop));
                let spawned = std::thread::Builder::new()
                    .name(format!("view-client-{n}"))
                    .spawn(move || serve(stream, addr, &hub, &meta, &stop));
                match spawned {
                    Ok(thread) => {
                        let mut list = connections.lock().unwrap_or_else(PoisonError::into_inner);
                        list.retain(|c| !c.thread.is_finished());
                        list.push(Connection {
                            stream: handle,
                            thread,
                        });
                    }
                    Err(e) => tracing::warn!(%addr, error = %e, "cannot start a client thread"),
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!(error = %e, "accept failed");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

/// Whether a `Sec-WebSocket-Protocol` request header offers our subprotocol.
fn offers_subprotocol(request: &Request) -> bool {
    request
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == protocol::SUBPROTOCOL)
}

fn handshake(stream: TcpStream) -> Result<WebSocket<TcpStream>, String> {
    let config = WebSocketConfig::default()
        // Client messages are small JSON operations.
        .max_message_size(Some(1 << 20))
        .max_frame_size(Some(1 << 20));
    let callback = |request: &Request, mut response: Response| {
        if offers_subprotocol(request) {
            response.headers_mut().insert(
                "Sec-WebSocket-Protocol",
                HeaderValue::from_static(protocol::SUBPROTOCOL),
            );
            Ok(response)
        } else {
            let mut refusal = ErrorResponse::new(Some(format!(
                "this server speaks the Foxglove WebSocket protocol: request the subprotocol {}\n",
                protocol::SUBPROTOCOL
            )));
            *refusal.status_mut() = StatusCode::BAD_REQUEST;
            Err(refusal)
        }
    };
    tungstenite::accept_hdr_with_config(stream, callback, Some(config)).map_err(|e| e.to_string())
}

fn is_would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io)
        if matches!(io.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut))
}

/// One connection, from the handshake to the close.
fn serve(stream: TcpStream, addr: SocketAddr, hub: &Hub, meta: &ServerMeta, stop: &AtomicBool) {
    let setup = stream
        .set_nodelay(true)
        .and_then(|()| stream.set_read_timeout(Some(HANDSHAKE_TIMEOUT)))
        .and_then(|()| stream.set_write_timeout(Some(STALL_TIMEOUT)));
    if let Err(e) = setup {
        tracing::warn!(%addr, error = %e, "cannot set up the client socket");
        return;
    }
    let mut ws = match handshake(stream) {
        Ok(ws) => ws,
        Err(e) => {
            tracing::info!(%addr, error = %e, "WebSocket handshake failed");
            return;
        }
    };
    let client = hub.connect(addr);
    tracing::info!(%addr, client = client.id, "client connected");
    let reason = run_connection(&mut ws, &client, hub, meta, stop);
    super::report_client_closed(&meta.reporter, &client, &reason);
    hub.disconnect(&client);
    let stats = &client.stats;
    tracing::info!(
        %addr,
        client = client.id,
        sent_messages = stats.sent_messages.load(Ordering::Relaxed),
        sent_bytes = stats.sent_bytes.load(Ordering::Relaxed),
        dropped_messages = stats.dropped_messages.load(Ordering::Relaxed),
        "client disconnected: {reason}"
    );
}

fn run_connection(
    ws: &mut WebSocket<TcpStream>,
    client: &Client,
    hub: &Hub,
    meta: &ServerMeta,
    stop: &AtomicBool,
) -> String {
    let metadata: Vec<(&str, String)> =
        meta.metadata.iter().map(|(k, v)| (*k, v.clone())).collect();
    let hello = [
        protocol::server_info(&meta.name, &meta.session_id, &metadata),
        protocol::advertise(&hub.channel_infos()),
    ];
    for text in hello {
        if let Err(e) = ws.send(Message::text(text)) {
            return format!("sending serverInfo: {e}");
        }
    }
    loop {
        if stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            let _ = ws.flush();
            return "server stopping".into();
        }
        if let Err(reason) = read_operations(ws, client, hub) {
            return reason;
        }
        // A bounded burst, so the client's operations are read even under a full queue.
        let mut next = client.next(POLL);
        let mut burst = 0;
        while let Some(out) = next.take() {
            if let Err(e) = send(ws, client, out) {
                return e;
            }
            burst += 1;
            if burst == BURST || stop.load(Ordering::Relaxed) {
                break;
            }
            next = client.next(Duration::ZERO);
        }
    }
}

fn send(ws: &mut WebSocket<TcpStream>, client: &Client, out: Outgoing) -> Result<(), String> {
    match out {
        Outgoing::Text(text) => ws.send(Message::text(text)).map_err(|e| write_failed(&e)),
        Outgoing::Data(m) => {
            // Nothing of tungstenite's may be half-written when our frame starts.
            ws.flush().map_err(|e| write_failed(&e))?;
            protocol::write_message_data(ws.get_mut(), m.subscription_id, m.log_time_ns, &m.data)
                .map_err(|e| write_failed(&tungstenite::Error::Io(e)))?;
            client.stats.sent_messages.fetch_add(1, Ordering::Relaxed);
            client
                .stats
                .sent_bytes
                .fetch_add(m.data.len() as u64, Ordering::Relaxed);
            Ok(())
        }
    }
}

fn write_failed(e: &tungstenite::Error) -> String {
    if is_would_block(e) {
        format!(
            "the client accepted nothing for {} s",
            STALL_TIMEOUT.as_secs()
        )
    } else {
        format!("write failed: {e}")
    }
}

/// Reads and handles every operation waiting on the socket, without blocking.
fn read_operations(
    ws: &mut WebSocket<TcpStream>,
    client: &Client,
    hub: &Hub,
) -> Result<(), String> {
    ws.get_ref()
        .set_nonblocking(true)
        .map_err(|e| format!("socket: {e}"))?;
    let result = loop {
        match ws.read() {
            Ok(Message::Text(text)) => handle_text(client, hub, text.as_str()),
            Ok(Message::Binary(_)) => client.push_text(protocol::status(
                StatusLevel::Error,
                "binary client messages are not supported (no clientPublish or services)",
            )),
            // Pings are answered by tungstenite; a close is answered, then reads end.
            Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => {}
            Ok(Message::Close(_)) => {}
            Err(e) if is_would_block(&e) => break Ok(()),
            Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                break Err("closed by the client".into());
            }
            Err(e) => break Err(format!("read failed: {e}")),
        }
    };
    ws.get_ref()
        .set_nonblocking(false)
        .map_err(|e| format!("socket: {e}"))?;
    result
}

fn handle_text(client: &Client, hub: &Hub, text: &str) {
    match protocol::parse_client_op(text) {
        Ok(ClientOp::Subscribe(list)) => {
            for (subscription, channel) in list {
                match client.subscribe(hub, subscription, channel) {
                    Ok(()) => tracing::info!(
                        addr = %client.addr,
                        subscription,
                        topic = hub.channel(channel).map(|c| c.info.topic.clone()).unwrap_or_default(),
                        "subscribed"
                    ),
                    Err(e) => {
                        client.push_text(protocol::status(StatusLevel::Error, &e.to_string()))
                    }
                }
            }
        }
        Ok(ClientOp::Unsubscribe(list)) => {
            for subscription in list {
                if !client.unsubscribe(subscription) {
                    client.push_text(protocol::status(
                        StatusLevel::Warning,
                        &format!("unsubscribe: no subscription {subscription}"),
                    ));
                }
            }
        }
        Ok(ClientOp::Unsupported(op)) => client.push_text(protocol::status(
            StatusLevel::Warning,
            &format!("operation \"{op}\" is not supported by this server"),
        )),
        Err(e) => client.push_text(protocol::status(StatusLevel::Error, &e.to_string())),
    }
}
