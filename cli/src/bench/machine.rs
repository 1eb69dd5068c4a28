//! What the benchmark ran on, and this process's peak memory.

use lidar2map::engine::runtime;

/// The CPU, its cores, the load and the ONNX Runtime build.
#[derive(Clone, Debug)]
pub struct Machine {
    pub cpu: String,
    pub cores: usize,
    pub load_average: String,
    pub ort_build: String,
}

impl Machine {
    /// Reads /proc now.
    pub fn describe() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".to_string());
        let load_average = std::fs::read_to_string("/proc/loadavg")
            .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
            .unwrap_or_else(|_| "unknown".to_string());
        Machine {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            load_average,
            ort_build: ort::info().to_string(),
        }
    }

    /// The JSON `machine` object.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "cpu": self.cpu,
            "cores": self.cores,
            "load_average": self.load_average,
            "onnxruntime": self.ort_build,
            "onnxruntime_expected_version": runtime::ORT_VERSION,
        })
    }
}

/// Peak resident memory of this process (`VmHWM` in /proc/self/status), KiB.
pub fn vm_hwm_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Resets `VmHWM` to the current resident size (Linux: `5` into /proc/self/clear_refs), so a
/// later [`vm_hwm_kib`] covers only what ran after; whether it could.
pub fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}
