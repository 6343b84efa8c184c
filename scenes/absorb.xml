<!-- Absorption only (albedo 0) in an environment: physical mode. The same file renders with
     volpath (-D integrator=volpath), whose unbiased result is the reference. -->
<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="64"/>
    <default name="scale" value="6"/>
    <default name="integrator" value="raycast"/>
    <integrator type="$integrator" id="integrator"/>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/>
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
        <rgb name="radiance" value="1.0, 0.8, 0.6"/>
    </emitter>

    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world">
            <scale value="1"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <float name="scale" value="$scale"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/absorb.vol"/>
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
