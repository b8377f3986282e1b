//! GPU adapters: the ones this machine offers, and which of them a cluster scheduler's GPU
//! id means.
//!
//! Schedulers (Ray, Slurm, Kubernetes device plugins) hand a worker a CUDA GPU id and set
//! `CUDA_VISIBLE_DEVICES`, which Vulkan ignores: every Vulkan process sees every GPU. So a
//! worker maps its id to a Vulkan adapter itself, by PCI bus id: [`list`] enumerates the
//! adapters (in the order [`crate::internals::gpu::gpu::GpuOptions::adapter_index`]
//! counts them), [`parse_nvidia_smi`] reads `nvidia-smi --query-gpu=index,uuid,pci.bus_id
//! --format=csv,noheader`, and [`adapter_for_gpu`] (pure, so testable on made-up lists)
//! picks the adapter. Without nvidia-smi the id is taken as a position among the NVIDIA
//! adapters sorted by PCI bus id, which is nvidia-smi's (and, with
//! `CUDA_DEVICE_ORDER=PCI_BUS_ID`, CUDA's) numbering.

use crate::Error;

/// One adapter as wgpu describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Adapter {
    /// Position in [`list`]: the value for `GpuOptions::adapter_index`.
    pub index: usize,
    /// The driver's name of the device.
    pub name: String,
    /// PCI vendor id (0x10de NVIDIA, 0x1002 AMD, 0x8086 Intel; 0x10005 Mesa for lavapipe).
    pub vendor: u32,
    /// PCI device id.
    pub device: u32,
    /// `DiscreteGpu`, `IntegratedGpu`, `VirtualGpu`, `Cpu` or `Other`.
    pub device_type: String,
    /// `Vulkan`, `Metal`, `Dx12`, ...
    pub backend: String,
    /// Driver name and version.
    pub driver: String,
    /// PCI bus id (`domain:bus:device.function`, hex), empty where the driver does not say.
    pub pci_bus_id: String,
}

/// NVIDIA's PCI vendor id.
pub const NVIDIA: u32 = 0x10de;

/// The adapters of this machine, in enumeration order.
pub fn list() -> Vec<Adapter> {
    tc3r_gpu::gpu::enumerate_adapters()
        .into_iter()
        .enumerate()
        .map(|(index, i)| Adapter {
            index,
            name: i.name,
            vendor: i.vendor,
            device: i.device,
            device_type: format!("{:?}", i.device_type),
            backend: format!("{:?}", i.backend),
            driver: format!("{} {}", i.driver, i.driver_info).trim().to_string(),
            pci_bus_id: i.device_pci_bus_id,
        })
        .collect()
}

/// One GPU as nvidia-smi numbers it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CudaGpu {
    /// nvidia-smi's index (PCI bus order).
    pub index: usize,
    /// `GPU-xxxxxxxx-...`.
    pub uuid: String,
    /// PCI bus id, e.g. `00000000:3B:00.0`.
    pub pci_bus_id: String,
}

/// Parse `nvidia-smi --query-gpu=index,uuid,pci.bus_id --format=csv,noheader` output.
pub fn parse_nvidia_smi(csv: &str) -> Result<Vec<CudaGpu>, Error> {
    csv.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').map(str::trim).collect();
            let bad = || {
                Error::Input(format!(
                    "nvidia-smi line `{l}`: expected `index, uuid, pci.bus_id` (--query-gpu=index,uuid,pci.bus_id --format=csv,noheader)"
                ))
            };
            if f.len() != 3 {
                return Err(bad());
            }
            Ok(CudaGpu {
                index: f[0].parse().map_err(|_| bad())?,
                uuid: f[1].to_string(),
                pci_bus_id: f[2].to_string(),
            })
        })
        .collect()
}

/// A PCI bus id as (domain, bus, device, function), whatever the spelling: nvidia-smi's
/// `00000000:3B:00.0`, Vulkan's `0000:3b:00.0`, or without the domain `3b:00.0`.
pub fn parse_pci_bus_id(s: &str) -> Option<(u32, u32, u32, u32)> {
    let s = s.trim();
    let (head, func) = s.rsplit_once('.')?;
    let parts: Vec<&str> = head.split(':').collect();
    let hex = |x: &str| u32::from_str_radix(x, 16).ok();
    let (dom, bus, dev) = match parts[..] {
        [d, b, v] => (hex(d)?, hex(b)?, hex(v)?),
        [b, v] => (0, hex(b)?, hex(v)?),
        _ => return None,
    };
    Some((dom, bus, dev, hex(func)?))
}

/// The `ordinal`-th GPU a process may use, as its scheduler named it: the `ordinal`-th
/// entry of `CUDA_VISIBLE_DEVICES` (a physical index or a UUID), or `ordinal` itself when
/// the variable is unset.
pub fn visible_device(ordinal: usize, cuda_visible_devices: Option<&str>) -> Result<String, Error> {
    match cuda_visible_devices {
        None => Ok(ordinal.to_string()),
        Some(v) => {
            let ids: Vec<&str> = v.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
            ids.get(ordinal).map(|s| s.to_string()).ok_or_else(|| {
                Error::Input(format!(
                    "GPU {ordinal} is not visible: CUDA_VISIBLE_DEVICES={v:?} lists {} device(s)",
                    ids.len()
                ))
            })
        }
    }
}

fn describe(adapters: &[Adapter]) -> String {
    if adapters.is_empty() {
        return "none".into();
    }
    adapters
        .iter()
        .map(|a| {
            format!(
                "#{} {} ({}, {}, vendor {:#x}, pci {})",
                a.index,
                a.name,
                a.backend,
                a.device_type,
                a.vendor,
                if a.pci_bus_id.is_empty() { "?" } else { &a.pci_bus_id }
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// Of several adapters of one device (e.g. Vulkan and DX12), the Vulkan one.
fn prefer_vulkan(mut found: Vec<&Adapter>) -> Vec<&Adapter> {
    if found.iter().any(|a| a.backend == "Vulkan") {
        found.retain(|a| a.backend == "Vulkan");
    }
    found
}

/// The index (into `adapters`) of the adapter that the scheduler's GPU id `gpu` means.
///
/// `gpu` is a physical index (`"2"`), a UUID (`"GPU-5f3a..."`, a prefix is enough) or a PCI
/// bus id. With `smi` (nvidia-smi's table, [`parse_nvidia_smi`]) an index or UUID is looked
/// up there and matched to the adapter with the same PCI bus id. Without it, an index `k`
/// means the k-th NVIDIA adapter by PCI bus id (the non-CPU adapters when there is no
/// NVIDIA one). Fails, listing the adapters, when nothing or more than one adapter matches.
pub fn adapter_for_gpu(adapters: &[Adapter], gpu: &str, smi: &[CudaGpu]) -> Result<usize, Error> {
    let gpu = gpu.trim();
    let by_bus = |bus: (u32, u32, u32, u32), what: &str| -> Result<usize, Error> {
        let found = prefer_vulkan(
            adapters
                .iter()
                .filter(|a| parse_pci_bus_id(&a.pci_bus_id) == Some(bus))
                .collect(),
        );
        match found[..] {
            [a] => Ok(a.index),
            [] => Err(Error::Input(format!(
                "GPU {what}: no adapter has PCI bus id {:04x}:{:02x}:{:02x}.{:x}; adapters: {}",
                bus.0,
                bus.1,
                bus.2,
                bus.3,
                describe(adapters)
            ))),
            _ => Err(Error::Input(format!(
                "GPU {what}: several adapters share its PCI bus id; adapters: {}",
                describe(adapters)
            ))),
        }
    };
    if gpu.contains(':') {
        let bus = parse_pci_bus_id(gpu).ok_or_else(|| Error::Input(format!("GPU `{gpu}`: not a PCI bus id")))?;
        return by_bus(bus, gpu);
    }
    if !smi.is_empty() {
        let row = match gpu.parse::<usize>() {
            Ok(i) => smi.iter().find(|g| g.index == i),
            Err(_) => {
                let rows: Vec<&CudaGpu> = smi.iter().filter(|g| g.uuid.starts_with(gpu)).collect();
                if rows.len() > 1 {
                    return Err(Error::Input(format!(
                        "GPU `{gpu}`: the UUID prefix matches several GPUs"
                    )));
                }
                rows.first().copied()
            }
        };
        let row = row.ok_or_else(|| {
            Error::Input(format!(
                "GPU `{gpu}` is not among nvidia-smi's: {}",
                smi.iter()
                    .map(|g| format!("{} {} {}", g.index, g.uuid, g.pci_bus_id))
                    .collect::<Vec<_>>()
                    .join("; ")
            ))
        })?;
        let bus = parse_pci_bus_id(&row.pci_bus_id)
            .ok_or_else(|| Error::Input(format!("nvidia-smi's PCI bus id `{}` is unreadable", row.pci_bus_id)))?;
        return by_bus(bus, &format!("{} ({})", row.index, row.uuid));
    }
    let k: usize = gpu.parse().map_err(|_| {
        Error::Input(format!(
            "GPU `{gpu}`: a UUID needs nvidia-smi's table to be matched to an adapter; pass a physical index or a PCI bus id"
        ))
    })?;
    let mut gpus: Vec<&Adapter> = adapters.iter().filter(|a| a.vendor == NVIDIA).collect();
    if gpus.is_empty() {
        gpus = adapters.iter().filter(|a| a.device_type != "Cpu").collect();
    }
    // One entry per device: Vulkan's where a device shows up under several backends.
    let mut per_device: Vec<&Adapter> = Vec::new();
    for a in &gpus {
        let bus = parse_pci_bus_id(&a.pci_bus_id);
        match per_device
            .iter_mut()
            .find(|b| bus.is_some() && parse_pci_bus_id(&b.pci_bus_id) == bus)
        {
            Some(b) if b.backend != "Vulkan" && a.backend == "Vulkan" => *b = a,
            Some(_) => {}
            None => per_device.push(a),
        }
    }
    if per_device.iter().all(|a| parse_pci_bus_id(&a.pci_bus_id).is_some()) {
        per_device.sort_by_key(|a| parse_pci_bus_id(&a.pci_bus_id));
    }
    per_device.get(k).map(|a| a.index).ok_or_else(|| {
        Error::Input(format!(
            "GPU {k}: only {} GPU adapter(s) here: {}",
            per_device.len(),
            describe(adapters)
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn a(index: usize, name: &str, vendor: u32, ty: &str, backend: &str, pci: &str) -> Adapter {
        Adapter {
            index,
            name: name.into(),
            vendor,
            device: 0x2330,
            device_type: ty.into(),
            backend: backend.into(),
            driver: String::new(),
            pci_bus_id: pci.into(),
        }
    }

    /// A 4-GPU node as Vulkan enumerates it: not in bus order, with lavapipe first.
    fn node() -> Vec<Adapter> {
        vec![
            a(0, "llvmpipe (LLVM 15)", 0x10005, "Cpu", "Vulkan", ""),
            a(
                1,
                "NVIDIA H100 80GB HBM3",
                NVIDIA,
                "DiscreteGpu",
                "Vulkan",
                "0000:bb:00.0",
            ),
            a(
                2,
                "NVIDIA H100 80GB HBM3",
                NVIDIA,
                "DiscreteGpu",
                "Vulkan",
                "0000:1b:00.0",
            ),
            a(
                3,
                "NVIDIA H100 80GB HBM3",
                NVIDIA,
                "DiscreteGpu",
                "Vulkan",
                "0000:3b:00.0",
            ),
            a(
                4,
                "NVIDIA H100 80GB HBM3",
                NVIDIA,
                "DiscreteGpu",
                "Vulkan",
                "0000:9b:00.0",
            ),
        ]
    }

    const SMI: &str = "0, GPU-aaaa1111-0000-0000-0000-000000000000, 00000000:1B:00.0\n\
                       1, GPU-bbbb2222-0000-0000-0000-000000000000, 00000000:3B:00.0\n\
                       2, GPU-cccc3333-0000-0000-0000-000000000000, 00000000:9B:00.0\n\
                       3, GPU-dddd4444-0000-0000-0000-000000000000, 00000000:BB:00.0\n";

    #[test]
    fn pci_bus_ids_compare_across_spellings() {
        assert_eq!(parse_pci_bus_id("00000000:3B:00.0"), Some((0, 0x3b, 0, 0)));
        assert_eq!(parse_pci_bus_id("0000:3b:00.0"), parse_pci_bus_id("00000000:3B:00.0"));
        assert_eq!(parse_pci_bus_id("3b:00.1"), Some((0, 0x3b, 0, 1)));
        assert_eq!(parse_pci_bus_id(""), None);
        assert_eq!(parse_pci_bus_id("GPU-123"), None);
    }

    #[test]
    fn smi_ids_and_uuids_map_by_pci_bus_id() {
        let smi = parse_nvidia_smi(SMI).unwrap();
        assert_eq!(smi.len(), 4);
        let ad = node();
        // nvidia-smi's order (bus order) differs from Vulkan's enumeration order.
        assert_eq!(adapter_for_gpu(&ad, "0", &smi).unwrap(), 2);
        assert_eq!(adapter_for_gpu(&ad, "1", &smi).unwrap(), 3);
        assert_eq!(adapter_for_gpu(&ad, "2", &smi).unwrap(), 4);
        assert_eq!(adapter_for_gpu(&ad, "3", &smi).unwrap(), 1);
        assert_eq!(adapter_for_gpu(&ad, "GPU-cccc3333", &smi).unwrap(), 4);
        assert_eq!(adapter_for_gpu(&ad, "0000:9b:00.0", &[]).unwrap(), 4);
        let e = adapter_for_gpu(&ad, "7", &smi).unwrap_err().to_string();
        assert!(e.contains("not among nvidia-smi's"), "{e}");
        assert!(parse_nvidia_smi("0, GPU-x").is_err());
    }

    #[test]
    fn without_smi_an_index_counts_nvidia_adapters_in_bus_order() {
        let ad = node();
        assert_eq!(adapter_for_gpu(&ad, "0", &[]).unwrap(), 2);
        assert_eq!(adapter_for_gpu(&ad, "3", &[]).unwrap(), 1);
        let e = adapter_for_gpu(&ad, "4", &[]).unwrap_err().to_string();
        assert!(e.contains("only 4 GPU adapter(s)") && e.contains("llvmpipe"), "{e}");
        let e = adapter_for_gpu(&ad, "GPU-aaaa", &[]).unwrap_err().to_string();
        assert!(e.contains("needs nvidia-smi"), "{e}");
    }

    #[test]
    fn a_device_under_two_backends_counts_once_and_vulkan_wins() {
        let ad = vec![
            a(0, "RTX", NVIDIA, "DiscreteGpu", "Dx12", "0000:02:00.0"),
            a(1, "RTX", NVIDIA, "DiscreteGpu", "Vulkan", "0000:02:00.0"),
            a(2, "RTX", NVIDIA, "DiscreteGpu", "Vulkan", "0000:01:00.0"),
        ];
        assert_eq!(adapter_for_gpu(&ad, "0", &[]).unwrap(), 2);
        assert_eq!(adapter_for_gpu(&ad, "1", &[]).unwrap(), 1);
        let smi = parse_nvidia_smi("0, GPU-a, 00000000:01:00.0\n1, GPU-b, 00000000:02:00.0").unwrap();
        assert_eq!(adapter_for_gpu(&ad, "1", &smi).unwrap(), 1);
        let e = adapter_for_gpu(&ad[..1], "0", &parse_nvidia_smi("0, GPU-a, 00000000:05:00.0").unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("no adapter has PCI bus id 0000:05:00.0"), "{e}");
    }

    #[test]
    fn no_nvidia_adapter_falls_back_to_the_other_gpus() {
        let ad = vec![
            a(0, "llvmpipe", 0x10005, "Cpu", "Vulkan", ""),
            a(1, "AMD Radeon", 0x1002, "DiscreteGpu", "Vulkan", ""),
            a(2, "Intel Arc", 0x8086, "DiscreteGpu", "Vulkan", ""),
        ];
        // No bus ids: enumeration order.
        assert_eq!(adapter_for_gpu(&ad, "0", &[]).unwrap(), 1);
        assert_eq!(adapter_for_gpu(&ad, "1", &[]).unwrap(), 2);
    }

    #[test]
    fn visible_devices_name_the_ordinal() {
        assert_eq!(visible_device(1, Some("3,1")).unwrap(), "1");
        assert_eq!(visible_device(0, Some("GPU-abc, 2")).unwrap(), "GPU-abc");
        assert_eq!(visible_device(2, None).unwrap(), "2");
        assert!(visible_device(2, Some("0,1")).is_err());
    }
}
