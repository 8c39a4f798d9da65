//! The wgpu device, the compiled kernels and the small helpers every engine part uses: buffers,
//! dispatch steps (pipeline + bind group + parameter block, all made once) and read-back.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use crate::GpuError;
use crate::shaders;

/// The kernels, in the order of [`SOURCES`].
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub(crate) enum K {
    Conv,
    Linear,
    InormStats,
    NormRelu,
    Residual,
    MaxpoolSigmoid,
    PyrL1,
    PyrL2,
    Patchify,
    Corr,
    CorrR0,
    LayerNorm,
    Add,
    Gather,
    SoftAgg,
    Scatter,
    GatePrep,
    GateCombine,
    Heads,
    /// [`shaders::PATCHIFY`] on the correlation storage (pyramid level 1 → patch store), in the
    /// correlation's precision; [`K::Patchify`] is the fp32 one (context patches).
    PatchifyG,
    BmScores,
    BmBest,
    /// [`shaders::CONV`] reading the voxel grid, stored in the correlation data's precision.
    ConvV,
}

/// The kernels that read or write the correlation data (pyramid levels, patch store), compiled
/// with `st = f16` when the engine runs the correlation in fp16.
const CORR_STORAGE: [K; 7] = [
    K::PyrL1,
    K::PyrL2,
    K::PatchifyG,
    K::Corr,
    K::CorrR0,
    K::BmScores,
    K::ConvV,
];

const SOURCES: [(K, &str); 23] = [
    (K::Conv, shaders::CONV),
    (K::Linear, shaders::LINEAR),
    (K::InormStats, shaders::INORM_STATS),
    (K::NormRelu, shaders::NORM_RELU),
    (K::Residual, shaders::RESIDUAL),
    (K::MaxpoolSigmoid, shaders::MAXPOOL_SIGMOID),
    (K::PyrL1, shaders::PYR_L1),
    (K::PyrL2, shaders::PYR_L2),
    (K::Patchify, shaders::PATCHIFY),
    (K::Corr, shaders::CORR),
    (K::CorrR0, shaders::CORR_R0),
    (K::LayerNorm, shaders::LAYERNORM),
    (K::Add, shaders::ADD),
    (K::Gather, shaders::GATHER),
    (K::SoftAgg, shaders::SOFTAGG),
    (K::Scatter, shaders::SCATTER),
    (K::GatePrep, shaders::GATE_PREP),
    (K::GateCombine, shaders::GATE_COMBINE),
    (K::Heads, shaders::HEADS),
    (K::PatchifyG, shaders::PATCHIFY),
    (K::BmScores, shaders::BM_SCORES),
    (K::BmBest, shaders::BM_BEST),
    (K::ConvV, shaders::CONV),
];

/// The storage precision of the correlation data (the feature pyramids of the ring, the patch
/// store and the correlation and block-matching kernels that read them) and of the voxel grid
/// uploaded per frame (the encoders' input: half the bytes of the largest per-frame transfer).
/// Products and sums stay f32 either way; the encoders' other activations stay f32.
///
/// [`GpuEngine::new`](crate::GpuEngine::new) takes it from the environment variable
/// `SDEVO_GPU_CORR` (`fp32`, `fp16` or `auto`; unset means `fp32`), so `sdevo run --backend gpu`
/// can pick it without a flag; [`GpuEngine::with_precision`](crate::GpuEngine::with_precision)
/// takes it as an argument.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// fp32 storage (the default, the one the parity tests at 1e-3 check).
    #[default]
    Fp32,
    /// fp16 storage (half the bytes); an error on an adapter without `shader-f16`.
    Fp16,
    /// fp16 when the adapter offers `shader-f16`, otherwise fp32.
    Auto,
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Precision, String> {
        match s {
            "fp32" => Ok(Precision::Fp32),
            "fp16" => Ok(Precision::Fp16),
            "auto" => Ok(Precision::Auto),
            other => Err(format!(
                "unknown correlation precision `{other}` (expected fp32, fp16 or auto)"
            )),
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::Fp32 => "fp32",
            Precision::Fp16 => "fp16",
            Precision::Auto => "auto",
        })
    }
}

impl Precision {
    /// The environment variable [`Precision::from_env`] reads.
    pub const ENV: &'static str = "SDEVO_GPU_CORR";

    /// `SDEVO_GPU_CORR` (`fp32` when unset); a value that is not `fp32`, `fp16` or `auto` is an
    /// error naming the variable.
    pub fn from_env() -> Result<Precision, GpuError> {
        match std::env::var(Self::ENV) {
            Err(std::env::VarError::NotPresent) => Ok(Precision::Fp32),
            Err(e) => Err(GpuError::Config(format!("{}: {e}", Self::ENV))),
            Ok(v) => v
                .trim()
                .parse()
                .map_err(|e: String| GpuError::Config(format!("{}: {e}", Self::ENV))),
        }
    }
}

/// Facts about the adapter the engine runs on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// Adapter name (for lavapipe: `llvmpipe (LLVM …)`).
    pub name: String,
    /// Backend (`Vulkan`, `Metal`, `Dx12`).
    pub backend: String,
    /// Driver name and version string.
    pub driver: String,
    /// Device type (`Cpu` for software rasterisers such as lavapipe).
    pub device_type: String,
    /// Whether the adapter offers `shader-f16` (what [`Precision::Fp16`] and
    /// [`Precision::Auto`] need for the fp16 correlation data).
    pub shader_f16: bool,
}

/// One dispatch: kernel, bind group and parameter block, made once; the workgroup counts are
/// fixed for the encoder plan and set per call elsewhere.
pub(crate) struct Step {
    pub k: K,
    pub bg: wgpu::BindGroup,
    pub params: wgpu::Buffer,
    pub wg: (u32, u32, u32),
}

/// The device and its kernels.
pub(crate) struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub summary: AdapterSummary,
    pipes: Vec<wgpu::ComputePipeline>,
    error: Arc<Mutex<Option<String>>>,
    pub max_binding: u64,
    /// Whether the correlation data is fp16 (the device was opened with `shader-f16`).
    pub corr_f16: bool,
    /// Bytes written to the device (buffer uploads and kernel parameters) and read back, since
    /// the device was opened.
    up_bytes: AtomicU64,
    down_bytes: AtomicU64,
}

/// Bytes that crossed between host and device ([`GpuEngine::traffic`](crate::GpuEngine::traffic)).
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct Traffic {
    /// Host → device: buffer uploads (voxel grids, edge arrays, hidden states, …) and the
    /// 64-byte parameter blocks of the kernels whose sizes change per call.
    pub up_bytes: u64,
    /// Device → host: read-backs (score maps, hidden states, heads, …).
    pub down_bytes: u64,
}

impl Traffic {
    /// `self − earlier`, per direction.
    pub fn since(self, earlier: Traffic) -> Traffic {
        Traffic {
            up_bytes: self.up_bytes - earlier.up_bytes,
            down_bytes: self.down_bytes - earlier.down_bytes,
        }
    }
}

/// Waits for a future that wgpu's native backends complete without an executor (adapter and
/// device requests resolve on first poll).
fn block_on<F: std::future::Future>(f: F) -> F::Output {
    let mut f = std::pin::pin!(f);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    loop {
        if let std::task::Poll::Ready(v) = f.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

/// Elementwise dispatch of `n` items on `per`-thread workgroups, 2-D past 65,535 groups.
pub(crate) fn grid(n: usize, per: usize) -> (u32, u32, u32) {
    let groups = n.div_ceil(per).max(1);
    let x = groups.min(65_535);
    (x as u32, groups.div_ceil(x) as u32, 1)
}

/// The adapter the GPU backend would use (Vulkan, Metal or DX12; high-performance preference,
/// software adapters allowed), and its summary.
fn find_adapter() -> Result<(wgpu::Adapter, AdapterSummary), GpuError> {
    let instance = wgpu::Instance::new(&wgpu::InstanceDescriptor {
        backends: wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12,
        ..Default::default()
    });
    let adapter = block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
    }))
    .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
    let info = adapter.get_info();
    let summary = AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        driver: format!("{} {}", info.driver, info.driver_info)
            .trim()
            .to_string(),
        device_type: format!("{:?}", info.device_type),
        shader_f16: adapter.features().contains(wgpu::Features::SHADER_F16),
    };
    Ok((adapter, summary))
}

/// Describes the adapter the GPU backend would use, without opening a device or compiling
/// kernels (cheap: for `--backend auto` decisions and reports).
pub fn probe_adapter() -> Result<AdapterSummary, GpuError> {
    find_adapter().map(|(_, s)| s)
}

impl AdapterSummary {
    /// A software rasteriser (lavapipe, WARP), slower than the CPU backend.
    pub fn is_software(&self) -> bool {
        self.device_type == "Cpu"
    }
}

impl Gpu {
    /// Finds an adapter (Vulkan, Metal or DX12; high-performance preference, software adapters
    /// allowed), opens a device with the adapter's own limits (and `shader-f16` when the
    /// correlation runs in fp16) and compiles every kernel.
    pub(crate) fn new(precision: Precision) -> Result<Gpu, GpuError> {
        let (adapter, summary) = find_adapter()?;
        let corr_f16 = match precision {
            Precision::Fp32 => false,
            Precision::Auto => summary.shader_f16,
            Precision::Fp16 if summary.shader_f16 => true,
            Precision::Fp16 => {
                return Err(GpuError::Config(format!(
                    "fp16 correlation asked for, but the adapter {} does not offer shader-f16 \
                     (use fp32 or auto)",
                    summary.name
                )));
            }
        };
        let features = if corr_f16 {
            wgpu::Features::SHADER_F16
        } else {
            wgpu::Features::empty()
        };
        let limits = adapter.limits();
        let (device, queue) = block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("sdevo"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(format!("{}: {e}", summary.name)))?;
        let error = Arc::new(Mutex::new(None::<String>));
        let sink = error.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut s) = sink.lock() {
                s.get_or_insert_with(|| e.to_string());
            }
        }));
        let max_binding =
            (limits.max_storage_buffer_binding_size as u64).min(limits.max_buffer_size);
        let mut gpu = Gpu {
            device,
            queue,
            summary,
            pipes: Vec::new(),
            error,
            max_binding,
            corr_f16,
            up_bytes: AtomicU64::new(0),
            down_bytes: AtomicU64::new(0),
        };
        for (k, src) in SOURCES {
            let prefix = if corr_f16 && CORR_STORAGE.contains(&k) {
                "enable f16;\nalias st = f16;\nalias xt = f16;\n"
            } else {
                "alias st = f32;\nalias xt = f32;\n"
            };
            let code = format!("{prefix}{}{}", shaders::HEADER, src);
            let module = gpu
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(&format!("{k:?}")),
                    source: wgpu::ShaderSource::Wgsl(code.into()),
                });
            let pipe = gpu
                .device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&format!("{k:?}")),
                    layout: None,
                    module: &module,
                    entry_point: Some("main"),
                    compilation_options: Default::default(),
                    cache: None,
                });
            gpu.pipes.push(pipe);
        }
        gpu.check("compiling the kernels")?;
        Ok(gpu)
    }

    /// The first device error since the last check, if any.
    pub(crate) fn check(&self, what: &str) -> Result<(), GpuError> {
        let taken = self.error.lock().ok().and_then(|mut s| s.take());
        match taken {
            Some(e) => Err(GpuError::Device(format!("{what}: {e}"))),
            None => Ok(()),
        }
    }

    /// A storage buffer of `n` f32 (at least one), optionally filled.
    pub(crate) fn buf(
        &self,
        label: &str,
        n: usize,
        init: Option<&[f32]>,
    ) -> Result<wgpu::Buffer, GpuError> {
        let size = (n.max(1) * 4) as u64;
        if size > self.max_binding {
            return Err(GpuError::TooLarge {
                what: label.to_string(),
                bytes: size,
                limit: self.max_binding,
            });
        }
        let usage = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC;
        Ok(match init {
            Some(data) => self
                .device
                .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents: bytemuck::cast_slice(data),
                    usage,
                }),
            None => self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            }),
        })
    }

    /// A zeroed storage buffer of `n` elements of the correlation data's type (f16 or f32).
    pub(crate) fn corr_buf(&self, label: &str, n: usize) -> Result<wgpu::Buffer, GpuError> {
        let size = (self.corr_elem() * n.max(2)).next_multiple_of(4) as u64;
        if size > self.max_binding {
            return Err(GpuError::TooLarge {
                what: label.to_string(),
                bytes: size,
                limit: self.max_binding,
            });
        }
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        }))
    }

    /// Bytes per element of the correlation data (2 in fp16, 4 in fp32).
    pub(crate) fn corr_elem(&self) -> usize {
        if self.corr_f16 { 2 } else { 4 }
    }

    /// A read-back buffer of `n` f32.
    pub(crate) fn staging(&self, n: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size: (n.max(2) * 4) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// A dispatch of kernel `k` on `bufs` (bindings 1…) with parameter block `p`.
    pub(crate) fn step(
        &self,
        k: K,
        p: [u32; 16],
        bufs: &[&wgpu::Buffer],
        wg: (u32, u32, u32),
    ) -> Step {
        let params = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::cast_slice(&p),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            });
        let layout = self.pipes[k as usize].get_bind_group_layout(0);
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: params.as_entire_binding(),
        }];
        for (i, b) in bufs.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: b.as_entire_binding(),
            });
        }
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("bg"),
            layout: &layout,
            entries: &entries,
        });
        Step { k, bg, params, wg }
    }

    /// Rewrites a step's parameter block (takes effect at the next submit).
    pub(crate) fn set(&self, s: &mut Step, p: [u32; 16], wg: (u32, u32, u32)) {
        self.upload(&s.params, 0, bytemuck::cast_slice(&p));
        s.wg = wg;
    }

    /// `queue.write_buffer`, counted in `Gpu::traffic`.
    pub(crate) fn upload(&self, buf: &wgpu::Buffer, offset: u64, data: &[u8]) {
        self.up_bytes
            .fetch_add(data.len() as u64, Ordering::Relaxed);
        self.queue.write_buffer(buf, offset, data);
    }

    /// Bytes uploaded and read back so far.
    pub(crate) fn traffic(&self) -> Traffic {
        Traffic {
            up_bytes: self.up_bytes.load(Ordering::Relaxed),
            down_bytes: self.down_bytes.load(Ordering::Relaxed),
        }
    }

    /// Records `steps` as one compute pass (wgpu orders dispatches that write a buffer before
    /// ones that read it).
    pub(crate) fn record<'s>(
        &self,
        enc: &mut wgpu::CommandEncoder,
        steps: impl IntoIterator<Item = &'s Step>,
    ) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: None,
            timestamp_writes: None,
        });
        for s in steps {
            if s.wg.0 == 0 || s.wg.1 == 0 || s.wg.2 == 0 {
                continue;
            }
            pass.set_pipeline(&self.pipes[s.k as usize]);
            pass.set_bind_group(0, &s.bg, &[]);
            pass.dispatch_workgroups(s.wg.0, s.wg.1, s.wg.2);
        }
    }

    /// A fresh command encoder.
    pub(crate) fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    /// Submits `enc` and waits for the device to finish it.
    pub(crate) fn finish(&self, enc: wgpu::CommandEncoder, what: &str) -> Result<(), GpuError> {
        self.queue.submit([enc.finish()]);
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Device(format!("{what}: {e}")))?;
        self.check(what)
    }

    /// Submits `enc` after appending copies of `(src, element offset, len)` into `staging`, waits,
    /// and hands the copied values, back to back, to `out` (elements of `T`: f32, or u16 for the
    /// bits of fp16 data; offsets and lengths in bytes must be multiples of 4).
    pub(crate) fn finish_read<T: bytemuck::Pod>(
        &self,
        mut enc: wgpu::CommandEncoder,
        staging: &wgpu::Buffer,
        parts: &mut [(&wgpu::Buffer, usize, &mut [T])],
        what: &str,
    ) -> Result<(), GpuError> {
        let sz = std::mem::size_of::<T>();
        let mut at = 0u64;
        for (src, off, dst) in parts.iter() {
            let bytes = std::mem::size_of_val(*dst) as u64;
            if bytes > 0 {
                enc.copy_buffer_to_buffer(src, (*off * sz) as u64, staging, at, bytes);
            }
            at += bytes;
        }
        self.queue.submit([enc.finish()]);
        self.down_bytes.fetch_add(at, Ordering::Relaxed);
        if at == 0 {
            return self.finish(self.encoder(), what);
        }
        let slice = staging.slice(..at);
        let done = Arc::new(Mutex::new(None));
        let flag = done.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            if let Ok(mut f) = flag.lock() {
                *f = Some(r.map_err(|e| e.to_string()));
            }
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Device(format!("{what}: {e}")))?;
        self.check(what)?;
        let mapped = done.lock().ok().and_then(|mut f| f.take());
        match mapped {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(GpuError::Device(format!("{what}: mapping: {e}"))),
            None => return Err(GpuError::Device(format!("{what}: mapping never completed"))),
        }
        {
            let view = slice.get_mapped_range();
            let all: &[T] = bytemuck::cast_slice(&view);
            let mut at = 0;
            for (_, _, dst) in parts.iter_mut() {
                let n = dst.len();
                dst.copy_from_slice(&all[at..at + n]);
                at += n;
            }
        }
        staging.unmap();
        Ok(())
    }
}
