//! spike
use iceoryx2::prelude::*;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_tunnel::Tunnel;
use zenoh::Wait;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let prefix = &args[1];
    let json = &args[2];
    let config = runtime::system_config(prefix)?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut zc = zenoh::Config::default();
    for kv in json.split(';') {
        let (k, v) = kv.split_once('=').unwrap();
        zc.insert_json5(k, v).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let session = zenoh::open(zc).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
    let carrier = ZenohCarrier::open(session.clone()).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut link = Link::new(node, Tunnel::new(carrier, &config))
        .with_filter(|n: &ServiceName| n.as_str().starts_with("anthrob/link/"));
    loop {
        link.discover().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        link.propagate().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        eprintln!("peers {:?}", session.info().peers_zid().wait().count());
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
}
