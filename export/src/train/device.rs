//! Where training runs: a Burn backend and one of its devices, named on the command line as
//! `--device flex | wgpu[:N | :cpu] | cuda[:N] | rocm[:N]`.
//!
//! Burn 0.22 dispatches at run time: tensors carry no backend type and a [`Device`] picks the
//! backend, so the student, the teacher, the losses and the loop are the same code on every
//! backend. Which backends a binary can use is fixed when it is built: Flex always, the
//! CubeCL runtimes by the cargo features `wgpu`, `cuda` and `rocm` of this crate (and of
//! `lidar2map-cli`). [`TrainDevice::parse`] reads the name, [`TrainDevice::open`] checks that
//! the backend is compiled in and that the device starts, each failure a typed error saying
//! what to do.
//!
//! wgpu adapters: `wgpu` is the adapter wgpu prefers (a GPU when there is one, else a CPU
//! adapter such as Mesa's lavapipe), `wgpu:N` the N-th discrete GPU, `wgpu:cpu` the CPU
//! adapter. CUDA and ROCm number their GPUs from 0; without an index, device 0.

use std::fmt;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::str::FromStr;

use burn::prelude::*;
use lidar2map::{Error, Result};

/// A training backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TrainBackend {
    /// Burn's Flex CPU backend (always compiled in; the default).
    Flex,
    /// wgpu (Vulkan, Metal, DX12) through CubeCL; cargo feature `wgpu`.
    Wgpu,
    /// CUDA through CubeCL; cargo feature `cuda`.
    Cuda,
    /// ROCm / HIP through CubeCL; cargo feature `rocm`.
    Rocm,
}

impl TrainBackend {
    /// Every backend, in the order the help text lists them.
    pub const ALL: [TrainBackend; 4] = [Self::Flex, Self::Wgpu, Self::Cuda, Self::Rocm];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Flex => "flex",
            Self::Wgpu => "wgpu",
            Self::Cuda => "cuda",
            Self::Rocm => "rocm",
        }
    }

    /// The cargo feature that compiles the backend in (`None` for Flex, always there).
    pub fn cargo_feature(self) -> Option<&'static str> {
        match self {
            Self::Flex => None,
            Self::Wgpu => Some("wgpu"),
            Self::Cuda => Some("cuda"),
            Self::Rocm => Some("rocm"),
        }
    }

    /// Whether this binary was built with the backend.
    pub fn compiled_in(self) -> bool {
        match self {
            Self::Flex => true,
            Self::Wgpu => cfg!(feature = "wgpu"),
            Self::Cuda => cfg!(feature = "cuda"),
            Self::Rocm => cfg!(feature = "rocm"),
        }
    }

    /// The backends this binary was built with.
    pub fn compiled() -> Vec<TrainBackend> {
        Self::ALL.into_iter().filter(|b| b.compiled_in()).collect()
    }
}

/// Which device of a backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum DeviceSelector {
    /// The backend's default device (wgpu: its preferred adapter; CUDA/ROCm: device 0).
    #[default]
    Default,
    /// The N-th device (wgpu: the N-th discrete GPU).
    Index(usize),
    /// wgpu's CPU adapter (lavapipe, WARP).
    Cpu,
}

/// A backend and one of its devices, as `--device` names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TrainDevice {
    /// The backend.
    pub backend: TrainBackend,
    /// The device of that backend.
    pub selector: DeviceSelector,
}

impl Default for TrainDevice {
    fn default() -> Self {
        Self::FLEX
    }
}

/// The accepted forms, for error messages and help.
pub const DEVICE_SYNTAX: &str = "flex, wgpu, wgpu:N, wgpu:cpu, cuda, cuda:N, rocm or rocm:N";

impl TrainDevice {
    /// The Flex CPU device.
    pub const FLEX: TrainDevice =
        TrainDevice { backend: TrainBackend::Flex, selector: DeviceSelector::Default };

    /// Reads a device name (`flex`, `wgpu`, `wgpu:1`, `wgpu:cpu`, `cuda:0`, `rocm`). Only the
    /// syntax is checked here; [`TrainDevice::open`] checks the build and the hardware.
    pub fn parse(text: &str) -> Result<Self> {
        let text = text.trim();
        let (name, index) = match text.split_once(':') {
            Some((n, i)) => (n, Some(i)),
            None => (text, None),
        };
        let backend = TrainBackend::ALL
            .into_iter()
            .find(|b| b.name() == name.to_ascii_lowercase())
            .ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "--device `{text}`: unknown backend `{name}`; expected {DEVICE_SYNTAX}"
                ))
            })?;
        let selector = match (backend, index) {
            (_, None) => DeviceSelector::Default,
            (TrainBackend::Flex, Some(_)) => {
                return Err(Error::InvalidArgument(format!(
                    "--device `{text}`: flex is one CPU device and takes no index; write `flex`"
                )))
            }
            (TrainBackend::Wgpu, Some(i)) if i.eq_ignore_ascii_case("cpu") => DeviceSelector::Cpu,
            (_, Some(i)) => DeviceSelector::Index(i.parse::<usize>().map_err(|_| {
                Error::InvalidArgument(format!(
                    "--device `{text}`: device index `{i}` is not a number (0, 1, ...){}",
                    if backend == TrainBackend::Wgpu { " or `cpu`" } else { "" }
                ))
            })?),
        };
        Ok(Self { backend, selector })
    }

    /// The plain (non-autodiff) Burn device, checked: the backend must be compiled in and the
    /// device must start and run a small computation. A device that does not exist or whose
    /// driver fails is an error naming it, never a panic.
    pub fn open(&self) -> Result<Device> {
        if !self.backend.compiled_in() {
            let feature = self.backend.cargo_feature().unwrap_or("");
            let built: Vec<&str> = TrainBackend::compiled().into_iter().map(TrainBackend::name).collect();
            return Err(Error::InvalidArgument(format!(
                "--device {self}: this binary was built without the {} backend (built with: {}); \
                 rebuild with the cargo feature `{feature}`, e.g. `cargo build --release -p lidar2map-cli \
                 --features {feature}`",
                self.backend.name(),
                built.join(", ")
            )));
        }
        let device = self.device_unchecked()?;
        probe(&device).map_err(|why| {
            Error::InvalidArgument(format!("--device {self}: the device did not start: {why}{}", self.hint()))
        })?;
        Ok(device)
    }

    /// [`TrainDevice::open`] with autodiff, the device training runs on.
    pub fn open_autodiff(&self) -> Result<Device> {
        Ok(self.open()?.autodiff())
    }

    fn hint(&self) -> &'static str {
        match self.backend {
            TrainBackend::Flex => "",
            TrainBackend::Wgpu => {
                "; list the adapters with `vulkaninfo --summary` (Debian: vulkan-tools), and on a \
                 machine without a GPU install Mesa's lavapipe (Debian: mesa-vulkan-drivers) and use \
                 `wgpu` or `wgpu:cpu`"
            }
            TrainBackend::Cuda => {
                "; check the driver with `nvidia-smi` (the CUDA backend needs libcuda and NVRTC) and \
                 the index against the GPUs it lists"
            }
            TrainBackend::Rocm => {
                "; check the driver with `rocm-smi` and the index against the GPUs it lists"
            }
        }
    }

    #[allow(unreachable_code, unused_variables)]
    fn device_unchecked(&self) -> Result<Device> {
        let index = match self.selector {
            DeviceSelector::Index(i) => i,
            _ => 0,
        };
        Ok(match self.backend {
            TrainBackend::Flex => Device::flex(),
            #[cfg(feature = "wgpu")]
            TrainBackend::Wgpu => {
                use burn::tensor::DeviceKind;
                Device::wgpu(match self.selector {
                    DeviceSelector::Default => DeviceKind::DefaultDevice,
                    DeviceSelector::Index(i) => DeviceKind::DiscreteGpu(i),
                    DeviceSelector::Cpu => DeviceKind::Cpu,
                })
            }
            #[cfg(feature = "cuda")]
            TrainBackend::Cuda => Device::cuda(index),
            #[cfg(feature = "rocm")]
            TrainBackend::Rocm => Device::rocm(index),
            #[allow(unreachable_patterns)]
            other => {
                return Err(Error::Internal(format!("backend {} is not compiled in", other.name())));
            }
        })
    }
}

impl fmt::Display for TrainDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.backend.name())?;
        match self.selector {
            DeviceSelector::Default => Ok(()),
            DeviceSelector::Index(i) => write!(f, ":{i}"),
            DeviceSelector::Cpu => f.write_str(":cpu"),
        }
    }
}

impl FromStr for TrainDevice {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

/// Runs a small computation on `device` and reads it back. Backends report a missing adapter
/// or driver by panicking inside their runtime; the panic is caught and its message returned.
fn probe(device: &Device) -> std::result::Result<(), String> {
    let run = catch_unwind(AssertUnwindSafe(|| {
        let t = Tensor::<1>::from_floats([1.0, 2.0, 3.0], device);
        (t.clone() * t).sum().into_data().try_to_vec::<f32>()
    }));
    match run {
        Ok(Ok(v)) if v.first().is_some_and(|x| (x - 14.0).abs() < 1e-4) => Ok(()),
        Ok(Ok(v)) => Err(format!("a test computation gave {v:?}, expected [14]")),
        Ok(Err(e)) => Err(format!("a test computation could not be read back: {e:?}")),
        Err(panic) => Err(panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "the backend panicked".into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(r: Result<TrainDevice>) -> String {
        r.expect_err("expected an error").to_string()
    }

    #[test]
    fn device_names_parse_and_print_back() {
        for (text, backend, selector) in [
            ("flex", TrainBackend::Flex, DeviceSelector::Default),
            ("wgpu", TrainBackend::Wgpu, DeviceSelector::Default),
            ("wgpu:1", TrainBackend::Wgpu, DeviceSelector::Index(1)),
            ("wgpu:cpu", TrainBackend::Wgpu, DeviceSelector::Cpu),
            ("cuda:0", TrainBackend::Cuda, DeviceSelector::Index(0)),
            ("cuda", TrainBackend::Cuda, DeviceSelector::Default),
            ("rocm:3", TrainBackend::Rocm, DeviceSelector::Index(3)),
        ] {
            let d = TrainDevice::parse(text).unwrap();
            assert_eq!((d.backend, d.selector), (backend, selector), "{text}");
            assert_eq!(d.to_string(), text);
        }
        assert_eq!(TrainDevice::default(), TrainDevice::FLEX);
    }

    #[test]
    fn bad_device_names_are_typed_errors_saying_what_to_write() {
        let m = message(TrainDevice::parse("tpu:0"));
        assert!(m.contains("unknown backend `tpu`") && m.contains("wgpu:N"), "{m}");
        let m = message(TrainDevice::parse("cuda:first"));
        assert!(m.contains("index `first` is not a number"), "{m}");
        let m = message(TrainDevice::parse("flex:1"));
        assert!(m.contains("takes no index"), "{m}");
        let m = message(TrainDevice::parse("cuda:cpu"));
        assert!(m.contains("not a number"), "{m}");
    }

    #[test]
    fn flex_opens_and_backends_not_built_name_their_feature() {
        TrainDevice::FLEX.open().unwrap();
        for backend in TrainBackend::ALL.into_iter().filter(|b| !b.compiled_in()) {
            let d = TrainDevice { backend, selector: DeviceSelector::Index(0) };
            let err = d.open().expect_err("a backend not compiled in opened");
            assert_eq!(err.code(), lidar2map::ErrorCode::InvalidArgument);
            let m = err.to_string();
            let feature = backend.cargo_feature().unwrap();
            assert!(m.contains("built without") && m.contains(&format!("`{feature}`")), "{m}");
        }
    }
}
