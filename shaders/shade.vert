#version 330
// The caricature: position through the camera; per vertex, its atlas coordinate and where the fitted
// face's vertex is in the current frame (eq. 8, projective texturing), its seam weight, how much it
// takes from the frame, and its diffuse light. outline_width > 0 draws the inverted hull for the cartoon outline.
// Two outputs of seven values in all: llvmpipe sets up every output per triangle and interpolates it
// per pixel block, and at a few dozen pixels a triangle that is most of the drawing's cost.
uniform mat4 model_to_clip;
uniform mat3 rotation;       // model → camera of the drawing
uniform mat3 fit_rotation;   // model → camera of the frame (differs from rotation in a fixed avatar view)
uniform vec3 light_direction;  // camera space, towards the light
uniform float outline_width;  // cm along the normal; 0 for the surface itself
uniform bool use_frame;       // false: the kept texture only
uniform bool projective;      // overlay: the frame colours every surface it shows, unlit
in vec3 position;
in vec3 normal;
in vec2 atlas_uv;
in float seam;
in vec2 frame_uv;            // the fitted (not exaggerated) vertex in the frame, [0, 1], image order
in float live;               // 1 inside the eyes, mouth and inner face, 0 outside
in float fitted_depth;       // the fitted vertex's depth in the frame's camera, [0, 1] as a depth buffer holds it
in float occludable;         // overlay: how much its test of what the frame hides applies (0 about eyes and mouth)
out vec4 coordinates;        // atlas uv, frame uv
out vec4 weights;            // seam weight, frame weight, diffuse light (overlay: occludable), fitted depth

// The current frame's colour is used where it sees the surface well; below this frontality the
// kept texture (seen better before) takes over.
const float LIVE_FRONTALITY_LOW = 0.25;
const float LIVE_FRONTALITY_HIGH = 0.55;

void main() {
    vec3 unit_normal = normalize(normal);
    float frontality = normalize(fit_rotation * unit_normal).z;
    float diffuse;
    float live_weight;
    if (projective) {
        // Overlay: drawn at the frame's own pose, a surface drawn is one the frame shows (what faces away
        // from it is culled), however obliquely, so it takes the frame's colour unless the fitted face
        // hides it there (the fragment shader's depth test); and the frame's pixels already hold its
        // light, which a light of the drawing's own would darken.
        // Unlit, the third weight carries the occlusion test's share instead of a light.
        diffuse = occludable;
        live_weight = use_frame ? 1.0 : 0.0;
    } else {
        diffuse = max(dot(normalize(rotation * unit_normal), normalize(light_direction)), 0.0);
        live_weight = use_frame ? live * smoothstep(LIVE_FRONTALITY_LOW, LIVE_FRONTALITY_HIGH, frontality) : 0.0;
    }
    coordinates = vec4(atlas_uv, frame_uv);
    weights = vec4(seam, live_weight, diffuse, fitted_depth);
    gl_Position = model_to_clip * vec4(position + outline_width * unit_normal, 1.0);
}
