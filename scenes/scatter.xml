<!-- Single scattering: the absorb blobs with albedo $albedo and a Henyey-Greenstein phase
     function (g = $g), lit by one directional light, no environment. The integrator is volpath
     (the reference): max_depth=2 counts exactly one scattering event, -D max_depth=-1 all of them.
     raycast (physical mode) adds the light scattered once: rcq compare scatter renders it against
     this volpath (-D integrator=raycast renders raycast: its max_depth 2 checked, review311). -->
<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="64"/>
    <default name="scale" value="6"/>
    <default name="integrator" value="volpath"/>
    <default name="max_depth" value="2"/>
    <default name="albedo" value="0.8"/>
    <default name="g" value="0.3"/>
    <integrator type="$integrator" id="integrator">
        <integer name="max_depth" value="$max_depth"/>
    </integrator>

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

    <emitter type="directional">
        <vector name="direction" value="-0.5, -1, -0.3"/>
        <rgb name="irradiance" value="3.0, 2.8, 2.5"/>
    </emitter>

    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world">
            <scale value="1"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="$albedo"/>
            <phase type="hg">
                <float name="g" value="$g"/>
            </phase>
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
