#version 330
// The caricature: position through the camera, normal to camera space, atlas coordinate, seam
// weight, and where the fitted face's vertex is in the current frame (eq. 8) with how much the
// inner face takes from it. outline_width > 0 draws the inverted hull for the cartoon outline.
uniform mat4 model_to_clip;
uniform mat3 rotation;       // model → camera of the drawing
uniform mat3 fit_rotation;   // model → camera of the frame (differs from rotation in a fixed avatar view)
uniform float outline_width;  // cm along the normal; 0 for the surface itself
uniform bool use_frame;       // false: the kept texture only
in vec3 position;
in vec3 normal;
in vec2 atlas_uv;
in float seam;
in vec2 frame_uv;            // the fitted (not exaggerated) vertex in the frame, [0, 1], image order
in float live;               // 1 inside the eyes, mouth and inner face, 0 outside
out vec3 camera_normal;
out vec2 texture_position;
out float seam_weight;
out vec2 frame_position;
out float live_weight;

// The current frame's colour is used where it sees the surface well; below this frontality the
// kept texture (seen better before) takes over.
const float LIVE_FRONTALITY_LOW = 0.25;
const float LIVE_FRONTALITY_HIGH = 0.55;

void main() {
    camera_normal = rotation * normal;
    texture_position = atlas_uv;
    seam_weight = seam;
    frame_position = frame_uv;
    float frontality = normalize(fit_rotation * normal).z;
    live_weight = use_frame ? live * smoothstep(LIVE_FRONTALITY_LOW, LIVE_FRONTALITY_HIGH, frontality) : 0.0;
    gl_Position = model_to_clip * vec4(position + outline_width * normalize(normal), 1.0);
}
