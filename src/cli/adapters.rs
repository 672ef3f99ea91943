//! `loopgan adapters`: the adapters wgpu sees, and the one loopgan picks.

use loopgan::gpu;

pub fn run() -> anyhow::Result<()> {
    let list = gpu::adapters();
    if list.is_empty() {
        println!(
            "no adapters: install a Vulkan driver (`apt-get install mesa-vulkan-drivers` gives lavapipe) or use --backend cpu"
        );
    }
    for (i, a) in list.iter().enumerate() {
        println!("{i}: {} ({:?}, {:?}, driver {} {})", a.name, a.backend, a.device_type, a.driver, a.driver_info);
    }
    if let Ok(ctx) = gpu::context() {
        println!("chosen: {} (set LOOPGAN_ADAPTER=<part of a name> to force another)", ctx.adapter_name());
    }
    Ok(())
}
