MODULE HilEgm
    !***********************************************************************************
    ! hil-gateway: stream the IRB 7600 (+ IRBT 7004 track) from the gateway over EGM.
    !
    ! The gateway (hilgw driver egm) is the UDP server; this controller is the client
    ! and sends to the UdpUc device "HilEgmDevice" (docs/egm/README.md, section 2).
    ! Joint mode: A1..A6 in degrees, the track as the first external joint in mm.
    !
    ! Streaming, not point-to-point: \NoWaitCond lets RAPID go on while EGM moves,
    ! \CondTime is long so that converging on a still target does not end the motion
    ! (the usual "EGM stops after a few seconds"), and only EGMStop ends it.
    ! \MaxSpeedDeviation is raised from ABB's 1 deg/s (the usual "far too slow").
    ! \CommTimeout is the gateway watchdog: without data for that long the controller
    ! raises 41822 and stops. Values here are starting points: read section 4.
    !***********************************************************************************

    ! Set TRUE (FlexPendant, RWS or a signal) to end the stream: the robot ramps out.
    PERS bool hil_egm_stop := FALSE;

    ! The name of the Transmission Protocol (UdpUc) device and of the EGM configuration
    ! ("External Motion Interface Data" in the Motion topic).
    CONST string hil_egm_device := "HilEgmDevice";
    CONST string hil_egm_config := "default";

    ! Convergence windows: deg for A1..A6, mm for the track. They only matter for the
    ! end of a motion, which \CondTime below keeps from happening while streaming.
    CONST egm_minmax hil_conv_rot := [-0.5, 0.5];
    CONST egm_minmax hil_conv_track := [-1, 1];

    ! Start here with a fine point: the gateway holds this pose until the loop streams.
    CONST jointtarget hil_start := [[0, 0, 0, 0, 30, 0], [1000, 9E9, 9E9, 9E9, 9E9, 9E9]];

    VAR egmident hil_egm_id;

    PROC main()
        hil_egm_stop := FALSE;
        MoveAbsJ hil_start, v200, fine, tool0;
        hil_egm_run;
    ENDPROC

    PROC hil_egm_run()
        EGMReset hil_egm_id;
        EGMGetId hil_egm_id;
        IF EGMGetState(hil_egm_id) <= EGM_STATE_CONNECTED THEN
            ! \CommTimeout: seconds without a sensor datagram before 41822.
            EGMSetupUC ROB_1, hil_egm_id, hil_egm_config, hil_egm_device \Joint \CommTimeout:=1;
        ENDIF

        ! \LpFilter: Hz; \SampleRate: ms (a multiple of 4; tell the driver --sample-rate);
        ! \MaxSpeedDeviation: deg/s (and mm/s for the track), above the fastest axis the loop
        ! commands (A4/A5 reach 100 deg/s on the 500/2.55; the track ~1000 mm/s).
        EGMActJoint hil_egm_id
            \Tool:=tool0 \WObj:=wobj0
            \J1:=hil_conv_rot \J2:=hil_conv_rot \J3:=hil_conv_rot
            \J4:=hil_conv_rot \J5:=hil_conv_rot \J6:=hil_conv_rot
            \J7:=hil_conv_track
            \LpFilter:=20 \SampleRate:=4 \MaxPosDeviation:=1000 \MaxSpeedDeviation:=120;

        ! \CondTime: one hour of convergence before the motion would end by itself;
        ! \RampInTime/\RampOutTime: s; \PosCorrGain: 0..1 (1: full position correction).
        EGMRunJoint hil_egm_id, EGM_STOP_HOLD \NoWaitCond
            \J1 \J2 \J3 \J4 \J5 \J6 \J7
            \CondTime:=3600 \RampInTime:=0.5 \RampOutTime:=0.5 \PosCorrGain:=1;

        WaitUntil hil_egm_stop \PollRate:=0.1;
        EGMStop hil_egm_id, EGM_STOP_HOLD;
        EGMReset hil_egm_id;

    ERROR
        IF ERRNO = ERR_UDPUC_COMM THEN
            ! 41822: no data from the gateway for \CommTimeout. Do not retry blindly: the
            ! gateway died or lost its link. An operator restarts the program.
            TPWrite "HilEgm: no data from the gateway (41822); EGM stopped.";
            EGMReset hil_egm_id;
            EXIT;
        ENDIF
        RAISE;
    ENDPROC
ENDMODULE
