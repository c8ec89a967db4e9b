"""GLSL for crawlies' forward pass: Lambert + Blinn–Phong with one 2 × 2 PCF shadow lookup.

pyrender's physically based ``mesh.frag`` (GGX, 3 × 3 bilinear PCF = 36 shadow-map reads per
fragment) cost ~60 ms per 640 × 480 frame on llvmpipe; the ground alone, which fills most of the
frame, took 40 ms of it. These shaders take pyrender's place for its ``mesh.vert`` / ``mesh.frag``
programs (same attribute locations, uniform names and ``#ifdef`` defines, which pyrender fills in),
and handle what crawlies' scenes use: directional lights, a base-colour factor and texture, vertex
colours and an emissive factor. Normals are transformed by the model matrix without an inverse
transpose: crawlies only draws rigidly placed meshes (creature vertices are placed on the CPU).
"""

from __future__ import annotations

MESH_VERT = """#version 330 core
layout(location = 0) in vec3 position;
#ifdef NORMAL_LOC
layout(location = NORMAL_LOC) in vec3 normal;
#endif
#ifdef TEXCOORD_0_LOC
layout(location = TEXCOORD_0_LOC) in vec2 texcoord_0;
#endif
#ifdef COLOR_0_LOC
layout(location = COLOR_0_LOC) in vec4 color_0;
#endif
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;
uniform mat4 V;
uniform mat4 P;

out vec3 frag_position;
out vec3 frag_normal;
out vec2 uv_0;
out vec4 color_multiplier;

void main()
{
    mat4 model = M * inst_m;
    vec4 world = model * vec4(position, 1.0);
    gl_Position = P * V * world;
    frag_position = world.xyz;
#ifdef NORMAL_LOC
    frag_normal = normalize(mat3(model) * normal);
#else
    frag_normal = vec3(0.0, 1.0, 0.0);
#endif
#ifdef TEXCOORD_0_LOC
    uv_0 = texcoord_0;
#else
    uv_0 = vec2(0.0);
#endif
#ifdef COLOR_0_LOC
    color_multiplier = color_0;
#else
    color_multiplier = vec4(1.0);
#endif
}
"""

MESH_FRAG = """#version 330 core
struct DirectionalLight {
    vec3 direction;
    vec3 color;
    float intensity;
#ifdef DIRECTIONAL_LIGHT_SHADOWS
    sampler2D shadow_map;
    mat4 light_matrix;
#endif
};

struct Material {
    vec3 emissive_factor;
    vec4 base_color_factor;
    float roughness_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 ambient_light;
uniform vec3 cam_pos;
uniform Material material;

in vec3 frag_position;
in vec3 frag_normal;
in vec2 uv_0;
in vec4 color_multiplier;

out vec4 frag_color;

const float PI = 3.141592653589793;

vec4 srgb_to_linear(vec4 srgb)
{
    vec3 low = srgb.rgb / 12.92;
    vec3 high = pow((srgb.rgb + 0.055) / 1.055, vec3(2.4));
    return vec4(mix(low, high, step(vec3(0.04045), srgb.rgb)), srgb.a);
}

#ifdef DIRECTIONAL_LIGHT_SHADOWS
// Fraction of the light blocked: a bilinear blend of the four nearest depth comparisons.
float shadow_amount(sampler2D shadow_map, mat4 light_matrix, float nl)
{
    vec4 proj = light_matrix * vec4(frag_position, 1.0);
    vec3 coords = proj.xyz / proj.w * 0.5 + 0.5;
    if (coords.z > 1.0) {
        return 0.0;
    }
    float compare = coords.z - max(0.002 * (1.0 - nl), 0.0004);
    vec2 size = vec2(textureSize(shadow_map, 0));
    vec2 texel = coords.xy * size - 0.5;
    vec2 f = fract(texel);
    vec2 base = (floor(texel) + 0.5) / size;
    vec2 step_uv = 1.0 / size;
    float lb = compare > texture(shadow_map, base).r ? 1.0 : 0.0;
    float rb = compare > texture(shadow_map, base + vec2(step_uv.x, 0.0)).r ? 1.0 : 0.0;
    float lt = compare > texture(shadow_map, base + vec2(0.0, step_uv.y)).r ? 1.0 : 0.0;
    float rt = compare > texture(shadow_map, base + step_uv).r ? 1.0 : 0.0;
    return mix(mix(lb, rb, f.x), mix(lt, rt, f.x), f.y);
}
#endif

void main()
{
    vec4 base_color = material.base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    base_color *= srgb_to_linear(texture(material.base_color_texture, uv_0));
#endif
    base_color *= color_multiplier;

    vec3 n = normalize(frag_normal);
    vec3 v = normalize(cam_pos - frag_position);
    float roughness = clamp(material.roughness_factor, 0.05, 1.0);
    float shininess = 2.0 / (roughness * roughness * roughness * roughness) - 2.0;
    float specular = 0.25 * (1.0 - roughness);

    vec3 color = base_color.rgb * ambient_light;
    for (int i = 0; i < MAX_DIRECTIONAL_LIGHTS; i++) {
        if (i >= n_directional_lights) {
            break;
        }
        vec3 l = normalize(-directional_lights[i].direction);
        float nl = max(dot(n, l), 0.0);
        if (nl <= 0.0) {
            continue;
        }
        vec3 h = normalize(l + v);
        float highlight = specular * pow(max(dot(n, h), 0.0), shininess);
        vec3 radiance = directional_lights[i].color * directional_lights[i].intensity;
        vec3 lit = (base_color.rgb / PI + highlight) * radiance * nl;
#ifdef DIRECTIONAL_LIGHT_SHADOWS
        lit *= 1.0 - shadow_amount(directional_lights[i].shadow_map, directional_lights[i].light_matrix, nl);
#endif
        color += lit;
    }
    color += material.emissive_factor;
    frag_color = vec4(pow(clamp(color, 0.0, 1.0), vec3(1.0 / 2.2)), base_color.a);
}
"""

#: Replacement sources for pyrender's shader file names.
SOURCES = {"mesh.vert": MESH_VERT, "mesh.frag": MESH_FRAG}
