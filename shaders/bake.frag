#version 330
// Colour from the frame where this texel is visible; alpha carries the frontality.
uniform sampler2D frame;         // the input frame, RGB
uniform sampler2D camera_depth;  // depth.vert's output, at BAKE_DEPTH_SCALE of the frame's size
uniform float depth_tolerance;   // in depth units: how far behind the visible surface still counts
in vec3 frame_position;
in float frontality;
out vec4 observed;
void main() {
    bool inside = all(greaterThanEqual(frame_position.xy, vec2(0.0))) && all(lessThanEqual(frame_position.xy, vec2(1.0)));
    float visible_depth = texture(camera_depth, frame_position.xy).r;
    bool seen = inside && frontality > 0.0 && frame_position.z <= visible_depth + depth_tolerance;
    observed = seen ? vec4(texture(frame, frame_position.xy).rgb, frontality) : vec4(0.0);
}
