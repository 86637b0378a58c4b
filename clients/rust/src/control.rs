//! Runtime parameter changes through the daemon's control service
//! (`panoptes/daemon/control`, iceoryx2 request-response): what `panoptes set` sends.

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use panoptes_proto::{CONTROL_OK, ControlRequest, ControlResponse, control_service_name};

use crate::error::{ClientError, Result};
use crate::ipc;

/// How often the request service is looked for and the answer polled.
const POLL: Duration = Duration::from_millis(2);

/// The control service of `node`'s domain, with this process's client port.
fn open_client(
    node: &Node<ipc::Service>,
    deadline: Instant,
) -> Result<iceoryx2::port::client::Client<ipc::Service, ControlRequest, (), ControlResponse, ()>> {
    let name = control_service_name();
    let service_name: ServiceName = name
        .as_str()
        .try_into()
        .map_err(|e| ClientError::Control(format!("{name}: {e:?}")))?;
    loop {
        match node
            .service_builder(&service_name)
            .request_response::<ControlRequest, ControlResponse>()
            .open()
        {
            Ok(service) => {
                return service.client_builder().create().map_err(|e| {
                    ClientError::Control(format!("cannot create a client of {name}: {e:?}"))
                });
            }
            Err(e) => {
                if Instant::now() >= deadline {
                    return Err(match e {
                        iceoryx2::service::builder::request_response::RequestResponseOpenError::DoesNotExist => {
                            ClientError::ServiceNotFound {
                                service: name,
                                domain: ipc::domain_of(node.config()),
                            }
                        }
                        other => ClientError::Control(format!("cannot open {name}: {other:?}")),
                    });
                }
                std::thread::sleep(POLL * 5);
            }
        }
    }
}

/// Asks the daemon to set `key` of the source or plugin `target` to `value` and waits for its
/// answer. Returns what the daemon did (for example which registers it wrote).
///
/// # Errors
/// [`ClientError::ServiceNotFound`] when no daemon runs in the domain within `timeout`;
/// [`ClientError::Refused`] with the daemon's reason (unknown target or key, bad value, device
/// error); [`ClientError::Control`] when the request cannot be sent or no answer comes.
pub fn set_parameter(
    node: &Node<ipc::Service>,
    target: &str,
    key: &str,
    value: &str,
    timeout: Duration,
) -> Result<String> {
    let deadline = Instant::now() + timeout;
    let request = ControlRequest::new(target, key, value).ok_or_else(|| {
        ClientError::Control(format!(
            "target, key or value too long (at most {}, {} and {} bytes)",
            panoptes_proto::CONTROL_TARGET_MAX,
            panoptes_proto::CONTROL_KEY_MAX,
            panoptes_proto::CONTROL_VALUE_MAX
        ))
    })?;
    let client = open_client(node, deadline)?;
    let pending = client
        .send_copy(request)
        .map_err(|e| ClientError::Control(format!("sending the request failed: {e:?}")))?;
    loop {
        match pending.receive() {
            Ok(Some(response)) => {
                let r: &ControlResponse = &response;
                let message = r.message().to_owned();
                return if r.code == CONTROL_OK {
                    Ok(message)
                } else {
                    Err(ClientError::Refused {
                        code: r.code,
                        message,
                    })
                };
            }
            Ok(None) => {}
            Err(e) => {
                return Err(ClientError::Control(format!(
                    "receiving the answer failed: {e:?}"
                )));
            }
        }
        if Instant::now() >= deadline {
            return Err(ClientError::Control(format!(
                "no answer from panoptesd within {:.1} s",
                timeout.as_secs_f64()
            )));
        }
        std::thread::sleep(POLL);
    }
}
