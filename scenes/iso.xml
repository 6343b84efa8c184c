<!-- A sharp iso-surface: a torus whose density falls off linearly from its core,
     classified with a thin window around the value 50 (figs. 6-7). -->
<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="128"/>
    <default name="shading" value="none"/>
    <default name="f" value="1"/>
    <default name="order" value="post"/>
    <default name="lo" value="49.5"/>
    <default name="hi" value="50.5"/>
    <integrator type="raycast" id="integrator">
        <string name="order" value="$order"/>
        <float name="samples_per_voxel" value="$f"/>
        <string name="shading" value="$shading"/>
        <string name="tf" value="window"/>
        <float name="tf_lo" value="$lo"/>
        <float name="tf_hi" value="$hi"/>
        <rgb name="tf_color" value="1, 0.85, 0.6"/>
        <float name="tf_alpha" value="0.9"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="36"/>
        <transform name="to_world">
            <lookat origin="0.4, 2.4, 3.0" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="constant">
        <rgb name="radiance" value="0.05, 0.06, 0.08"/>
    </emitter>

    <!-- lights the samples when shading="phong" -->
    <emitter type="directional">
        <vector name="direction" value="-0.4, -1, -0.6"/>
        <rgb name="irradiance" value="1.0, 0.97, 0.9"/>
    </emitter>

    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world">
            <scale value="1"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/iso.vol"/>
                <!-- float32 lookups on CUDA too (its texture unit interpolates with 8-bit weights) -->
                <boolean name="accel" value="false"/>
                <transform name="to_world">
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
            <scale value="1"/>
                </transform>
            </volume>
        </medium>
    </shape>
</scene>
