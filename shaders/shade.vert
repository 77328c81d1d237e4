#version 330
// The caricature: position through the camera, normal to camera space, atlas coordinate and
// seam weight passed on. outline_width > 0 draws the inverted hull for the cartoon outline.
uniform mat4 model_to_clip;
uniform mat3 rotation;
uniform float outline_width;  // cm along the normal; 0 for the surface itself
in vec3 position;
in vec3 normal;
in vec2 atlas_uv;
in float seam;
out vec3 camera_normal;
out vec2 texture_position;
out float seam_weight;
void main() {
    camera_normal = rotation * normal;
    texture_position = atlas_uv;
    seam_weight = seam;
    gl_Position = model_to_clip * vec4(position + outline_width * normalize(normal), 1.0);
}
