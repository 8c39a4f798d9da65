//! The thread that pulls one camera stream into its ring.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use events::{CameraStream, StreamStatus};

use crate::{Msg, Pacer, RingProducer};

/// How a pump runs.
#[derive(Clone, Default)]
pub struct PumpConfig {
    /// Release each batch when its watermark is due (replay at a speed); `None` = as fast as the
    /// ring allows.
    pub pacer: Option<Arc<Pacer>>,
    /// Set to stop the pump after the current batch (the stream is not asked for more).
    pub stop: Arc<AtomicBool>,
}

/// Starts a thread that calls `stream.next_batch` until the stream ends or fails, numbering the
/// batches, counting them in the stream's health and pushing them into `ring` by its policy.
/// The ring always receives a terminal `End` or `Failed` message last.
pub fn spawn_pump(
    mut stream: Box<dyn CameraStream>,
    mut ring: RingProducer,
    config: PumpConfig,
) -> std::io::Result<JoinHandle<()>> {
    let name = format!("sdevo-{}", stream.camera().name());
    std::thread::Builder::new().name(name).spawn(move || {
        let health = stream.health();
        let mut seq = 0u64;
        loop {
            if config.stop.load(Ordering::Relaxed) {
                ring.push(Msg::End);
                return;
            }
            let mut batch = ring.take_empty();
            batch.camera = stream.camera();
            let status = stream.next_batch(&mut batch);
            let status = match status {
                Ok(s) => s,
                Err(e) => {
                    ring.push(Msg::Failed(e));
                    return;
                }
            };
            batch.seq = seq;
            seq += 1;
            health.add_batches(1);
            health.add_events(batch.events.len() as u64);
            if let Some(p) = &config.pacer
                && batch.watermark > events::SensorTime::MIN
            {
                p.wait_for(batch.watermark.0);
            }
            ring.push(Msg::Batch(batch));
            if status == StreamStatus::End {
                ring.push(Msg::End);
                return;
            }
        }
    })
}
