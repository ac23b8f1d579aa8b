// metapose off-screen renderer: one draw per instance, per-draw uniforms at a dynamic offset.
//
// Frames: model (mm) --model_view--> camera (OpenCV: x right, y down, z forward, mm)
//         --proj--> clip. `proj` is the exact pinhole projection from K (see projection.rs).

struct Draw {
    // Model -> camera, mm (column-major, rotation + translation).
    model_view: mat4x4<f32>,
    // Camera -> clip (exact pinhole from K, OpenCV pixel convention, y flipped).
    proj: mat4x4<f32>,
    // xyz: unit direction towards the light, camera frame.
    light_dir: vec4<f32>,
    // rgb: light colour; a: unused.
    light_color: vec4<f32>,
    // x: ambient, y: diffuse, z: 1 when the mesh has a texture.
    params: vec4<f32>,
    // x: instance id written to the id mask (0 = background).
    id: vec4<u32>,
};

@group(0) @binding(0) var<uniform> draw: Draw;
@group(1) @binding(0) var tex: texture_2d<f32>;
@group(1) @binding(1) var tex_sampler: sampler;

struct VertexIn {
    @location(0) position_mm: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
    @location(3) uv: vec2<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) pos_cam: vec3<f32>,
    @location(1) normal_cam: vec3<f32>,
    @location(2) color: vec4<f32>,
    @location(3) uv: vec2<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var out: VertexOut;
    let p = draw.model_view * vec4<f32>(v.position_mm, 1.0);
    out.clip = draw.proj * p;
    out.pos_cam = p.xyz;
    out.normal_cam = (draw.model_view * vec4<f32>(v.normal, 0.0)).xyz;
    out.color = v.color;
    out.uv = v.uv;
    return out;
}

struct MainOut {
    @location(0) color: vec4<f32>,
    @location(1) depth_mm: f32,
    @location(2) id: u32,
};

@fragment
fn fs_main(in: VertexOut) -> MainOut {
    var out: MainOut;
    // PLY texture coordinates have v up; image rows go down.
    let texel = textureSample(tex, tex_sampler, vec2<f32>(in.uv.x, 1.0 - in.uv.y));
    var albedo = in.color.rgb;
    if (draw.params.z > 0.5) {
        albedo = albedo * texel.rgb;
    }
    // Two-sided lighting: meshes are not consistently wound, so face the normal to the camera.
    var n = in.normal_cam;
    let len = length(n);
    if (len > 0.0) {
        n = n / len;
    }
    if (dot(n, -in.pos_cam) < 0.0) {
        n = -n;
    }
    let lambert = max(dot(n, normalize(draw.light_dir.xyz)), 0.0);
    let shade = draw.params.x + draw.params.y * lambert;
    out.color = vec4<f32>(clamp(albedo * shade * draw.light_color.rgb, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    out.depth_mm = in.pos_cam.z;
    out.id = draw.id.x;
    return out;
}

@fragment
fn fs_depth(in: VertexOut) -> @location(0) f32 {
    return in.pos_cam.z;
}
