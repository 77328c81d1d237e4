#version 330
// The fitted mesh laid out in the atlas: each texel learns where in the frame it was seen,
// at what depth, and how frontally (eq. 8: T_m = c T_i + d is the camera's projection).
uniform mat4 model_to_clip;
uniform mat3 rotation;      // model → camera, for normals
in vec3 position;
in vec3 normal;
in vec2 atlas_uv;
out vec3 frame_position;    // x, y in [0, 1] of the frame (image order), z: depth in [0, 1]
out float frontality;
void main() {
    vec4 clip = model_to_clip * vec4(position, 1.0);
    frame_position = clip.xyz * 0.5 + 0.5;
    frontality = normalize(rotation * normal).z;
    gl_Position = vec4(atlas_uv * 2.0 - 1.0, 0.0, 1.0);
}
