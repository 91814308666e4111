//! The device a GPU build runs on: created here (adapter with its real limits) or brought by
//! the library user, plus the error plumbing that keeps wgpu errors from panicking.

use super::GpuError;
use std::sync::{Arc, Mutex};

/// A wgpu device and queue, with what the builder needs to know about them.
///
/// Every wgpu call of the builder runs inside error scopes ([`GpuContext::scoped`]), so a
/// validation or out-of-memory error becomes a [`GpuError`], never a panic of wgpu's default
/// handler. For a device created here, uncaptured errors and device loss are also recorded.
#[derive(Clone)]
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    /// Device loss reported by the callback (only for devices created here).
    lost: Arc<Mutex<Option<String>>>,
    /// Errors no scope caught (only for devices created here).
    uncaptured: Arc<Mutex<Vec<String>>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.description())
            .finish()
    }
}

/// How [`GpuContext::with_options`] sets up the wgpu instance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ContextOptions {
    /// wgpu's validation of indirect dispatch arguments (`InstanceFlags::VALIDATION_INDIRECT_CALL`):
    /// a hidden validation dispatch and two barriers before every indirect dispatch. Off by
    /// default: the GPU planner clamps every dispatch size it writes to
    /// `max_compute_workgroups_per_dimension` itself. On, it is there to compare against.
    pub indirect_validation: bool,
}

impl GpuContext {
    /// Opens the adapter wgpu picks (honouring `WGPU_ADAPTER_NAME`, `WGPU_BACKEND` and
    /// `WGPU_POWER_PREF`; high performance by default) and a device with the adapter's real
    /// limits, plus timestamp queries when the adapter has them; wgpu's indirect-call
    /// validation off ([`ContextOptions::default`]).
    pub fn new() -> Result<GpuContext, GpuError> {
        GpuContext::with_options(ContextOptions::default())
    }

    /// [`GpuContext::new`] with the given options.
    pub fn with_options(options: ContextOptions) -> Result<GpuContext, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        // The option wins over WGPU_VALIDATION_INDIRECT_CALL: a comparison must know what ran.
        desc.flags.set(
            wgpu::InstanceFlags::VALIDATION_INDIRECT_CALL,
            options.indirect_validation,
        );
        if std::env::var_os("WGPU_BACKEND").is_none() {
            // GL through EGL may exist without a GPU behind it; Vulkan, Metal and DX12 say what
            // hardware they drive.
            desc.backends = wgpu::Backends::PRIMARY;
        }
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(wgpu::util::initialize_adapter_from_env_or_default(
            &instance, None,
        ))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let wanted = wgpu::Features::TIMESTAMP_QUERY;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("sahbvh"),
            required_features: adapter.features() & wanted,
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::RequestDevice {
            adapter: describe(&info),
            message: e.to_string(),
        })?;
        let lost = Arc::new(Mutex::new(None));
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        {
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, message| {
                *lost.lock().expect("lost flag") = Some(format!("{reason:?}: {message}"));
            });
            let uncaptured = uncaptured.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                log::error!("wgpu error outside the builder's scopes: {e}");
                uncaptured.lock().expect("error list").push(e.to_string());
            }));
        }
        log::info!("GPU: {}", describe(&info));
        Ok(GpuContext {
            device,
            queue,
            info,
            lost,
            uncaptured,
        })
    }

    /// Wraps a device the caller already has (their renderer's, say). The builder uses its
    /// features and limits as they are; it installs no callbacks on it.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> GpuContext {
        let info = device.adapter_info();
        GpuContext {
            device,
            queue,
            info,
            lost: Arc::new(Mutex::new(None)),
            uncaptured: Arc::new(Mutex::new(Vec::new())),
        }
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// The adapter's identity.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Adapter name, backend and driver, in words.
    pub fn description(&self) -> String {
        describe(&self.info)
    }

    /// Whether GPU timestamps can time each stage.
    pub fn has_timestamps(&self) -> bool {
        self.device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// Runs `f` inside validation, out-of-memory and internal error scopes; any error they
    /// catch (or a device loss) becomes [`GpuError::Wgpu`] naming `during`.
    pub fn scoped<T>(&self, during: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        let internal = self.device.push_error_scope(wgpu::ErrorFilter::Internal);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let value = f();
        let errors = [validation.pop(), oom.pop(), internal.pop()].map(pollster::block_on);
        if let Some(e) = errors.into_iter().flatten().next() {
            return Err(GpuError::Wgpu {
                during: during.to_string(),
                message: e.to_string(),
            });
        }
        self.check_alive(during)?;
        Ok(value)
    }

    /// Fails when the device was lost or an error escaped every scope.
    pub fn check_alive(&self, during: &str) -> Result<(), GpuError> {
        if let Some(reason) = self.lost.lock().expect("lost flag").clone() {
            return Err(GpuError::DeviceLost {
                during: during.to_string(),
                reason,
            });
        }
        if let Some(message) = self.uncaptured.lock().expect("error list").pop() {
            return Err(GpuError::Wgpu {
                during: during.to_string(),
                message,
            });
        }
        Ok(())
    }

    /// Blocks until the queue is idle.
    pub fn wait(&self, during: &str) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Wgpu {
                during: during.to_string(),
                message: e.to_string(),
            })?;
        self.check_alive(during)
    }
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    let driver = [info.driver.as_str(), info.driver_info.as_str()]
        .into_iter()
        .filter(|s| !s.is_empty())
        .collect::<Vec<_>>()
        .join(" ");
    let driver = if driver.is_empty() {
        "unknown driver".to_string()
    } else {
        format!("driver {driver}")
    };
    format!("{} ({:?}, {driver})", info.name, info.backend)
}
