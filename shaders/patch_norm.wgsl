// Differentiable patch normalisation over planes of h × w (x: [n, c, h, w]).
//
// Each plane is split into patch × patch cells from the top-left (edge cells
// smaller); each cell becomes (x − μ)/sqrt(σ² + eps), σ² biased. One thread per
// cell, which sums its cell in a fixed order: cells are small (SeqSLAM's are 8×8),
// there are many of them, and no reduction crosses threads, so results are
// deterministic. Statistics are two-pass (mean, then squared deviations).

struct Params {
    cells: u32, h: u32, w: u32, side: u32,
    cells_x: u32, per_plane: u32, eps: f32, groups_x: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<storage, read> g: array<f32>;

struct Cell {
    base: u32, y0: u32, y1: u32, x0: u32, x1: u32, m: f32, mean: f32, inv: f32,
}

fn cell(id: u32) -> Cell {
    var c: Cell;
    let plane = id / P.per_plane;
    let r = id % P.per_plane;
    c.base = plane * P.h * P.w;
    c.y0 = (r / P.cells_x) * P.side;
    c.x0 = (r % P.cells_x) * P.side;
    c.y1 = min(c.y0 + P.side, P.h);
    c.x1 = min(c.x0 + P.side, P.w);
    c.m = f32((c.y1 - c.y0) * (c.x1 - c.x0));
    var s = 0.0;
    for (var i = c.y0; i < c.y1; i++) {
        for (var j = c.x0; j < c.x1; j++) {
            s += x[c.base + i * P.w + j];
        }
    }
    c.mean = s / c.m;
    var q = 0.0;
    for (var i = c.y0; i < c.y1; i++) {
        for (var j = c.x0; j < c.x1; j++) {
            let d = x[c.base + i * P.w + j] - c.mean;
            q += d * d;
        }
    }
    c.inv = 1.0 / sqrt(q / c.m + P.eps);
    return c;
}

@compute @workgroup_size(64, 1, 1)
fn forward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * P.groups_x * 64u;
    if (id >= P.cells) {
        return;
    }
    let c = cell(id);
    for (var i = c.y0; i < c.y1; i++) {
        for (var j = c.x0; j < c.x1; j++) {
            let k = c.base + i * P.w + j;
            y[k] = (x[k] - c.mean) * c.inv;
        }
    }
}

// y here is dx = inv·(g − mean(g) − x̂·mean(g·x̂)) over the cell (layer norm's backward).
@compute @workgroup_size(64, 1, 1)
fn backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let id = gid.x + gid.y * P.groups_x * 64u;
    if (id >= P.cells) {
        return;
    }
    let c = cell(id);
    var sg = 0.0;
    var sgx = 0.0;
    for (var i = c.y0; i < c.y1; i++) {
        for (var j = c.x0; j < c.x1; j++) {
            let k = c.base + i * P.w + j;
            sg += g[k];
            sgx += g[k] * (x[k] - c.mean) * c.inv;
        }
    }
    let mg = sg / c.m;
    let mgx = sgx / c.m;
    for (var i = c.y0; i < c.y1; i++) {
        for (var j = c.x0; j < c.x1; j++) {
            let k = c.base + i * P.w + j;
            y[k] = c.inv * (g[k] - mg - (x[k] - c.mean) * c.inv * mgx);
        }
    }
}
