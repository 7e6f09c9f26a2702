within ;
package NWMR "Nonholonomic wheeled mobile robot: Modelica twin of the NWMRPlant FMU"

  function sat "Symmetric torque saturation; tau_max <= 0 means no saturation"
    input Real u(unit="N.m") "Commanded torque";
    input Real tau_max(unit="N.m") "Saturation limit (<= 0: none)";
    output Real y(unit="N.m") "Saturated torque";
  algorithm
    y := if tau_max <= 0 then u else max(-tau_max, min(tau_max, u));
    annotation (Inline=true, Documentation(info="<html>
<p><code>y = u</code> if <code>tau_max &le; 0</code>, else
<code>max(-tau_max, min(tau_max, u))</code>.</p></html>"));
  end sat;

  model Plant "Reduced dynamics of the NWMR: kinematics (4)-(5) and S^T-reduction of (1)-(2)"
    // ---- parameters (names, units and defaults identical to the NWMRPlant FMU) ----
    parameter Real m0(unit="kg") = 4.5 "Nominal mass (Table 1)";
    parameter Real I0(unit="kg.m2") = 0.56 "Nominal yaw moment of inertia (Table 1)";
    parameter Real r(unit="m") = 0.042 "Wheel radius";
    parameter Real b(unit="m") = 0.186 "Half track width (wheel to axle midpoint)";
    parameter Real h(unit="m") = 0.110 "Distance from mass centre O_m to axle midpoint O_l";
    parameter Real dm(unit="kg") = 0 "Payload mass (paper's load test: 3.6)";
    parameter Real dI(unit="kg.m2") = 0 "Payload inertia (paper's load test: 0.01)";
    parameter Real c_v(unit="N.m.s/rad") = 0 "Viscous wheel friction coefficient";
    parameter Real c_c(unit="N.m") = 0 "Coulomb wheel friction torque";
    parameter Real w_c(unit="rad/s") = 0.1 "Coulomb smoothing speed (tanh(omega/w_c))";
    parameter Real T_act(unit="s") = 0 "First-order actuator lag time constant (0: no lag)";
    parameter Real tau_max(unit="N.m") = 0 "Torque saturation (0: none)";
    parameter Real x0(unit="m") = 0 "Initial x";
    parameter Real y0(unit="m") = 0 "Initial y";
    parameter Real phi0(unit="rad") = 0 "Initial heading";
    parameter Real v0(unit="m/s") = 0 "Initial forward speed";
    parameter Real omega0(unit="rad/s") = 0 "Initial yaw rate";
    final parameter Real m(unit="kg") = m0 + dm "Total mass";
    final parameter Real I(unit="kg.m2") = I0 + dI "Total yaw inertia";

    // ---- inputs ----
    input Real tau_R(unit="N.m") "Right wheel torque command (paper's tau_1)";
    input Real tau_L(unit="N.m") "Left wheel torque command (paper's tau_2)";
    input Real F_d(unit="N") "Generalised disturbance force (paper's d_1)";
    input Real T_d(unit="N.m") "Generalised disturbance torque (paper's d_2)";

    // ---- states / outputs ----
    output Real x(unit="m", start=0) "Posture x_g";
    output Real y(unit="m", start=0) "Posture y_g";
    output Real phi(unit="rad", start=0) "Heading phi_g (continuous, not wrapped)";
    output Real v(unit="m/s", start=0) "Forward speed";
    output Real omega(unit="rad/s", start=0) "Yaw rate";
    output Real theta_R(unit="rad", start=0) "Right wheel angle";
    output Real theta_L(unit="rad", start=0) "Left wheel angle";
    output Real omega_R(unit="rad/s") "Right wheel speed";
    output Real omega_L(unit="rad/s") "Left wheel speed";
    output Real tau_R_act(unit="N.m") "Applied right torque (after saturation and lag)";
    output Real tau_L_act(unit="N.m") "Applied left torque (after saturation and lag)";

    // actuator lag states, as in the FMU: always present, frozen at 0 when T_act = 0
    Real tau_R_lag(unit="N.m", start=0) "Actuator lag state, right";
    Real tau_L_lag(unit="N.m", start=0) "Actuator lag state, left";

  protected
    Real tf_R(unit="N.m") "Friction torque on the right wheel";
    Real tf_L(unit="N.m") "Friction torque on the left wheel";

  initial equation
    x = x0;
    y = y0;
    phi = phi0;
    v = v0;
    omega = omega0;
    theta_R = 0;
    theta_L = 0;
    tau_R_lag = 0;
    tau_L_lag = 0;

  equation
    // actuator: saturation, then optional first-order lag
    der(tau_R_lag) = if T_act > 0 then (sat(tau_R, tau_max) - tau_R_lag)/T_act else 0;
    der(tau_L_lag) = if T_act > 0 then (sat(tau_L, tau_max) - tau_L_lag)/T_act else 0;
    tau_R_act = if T_act > 0 then tau_R_lag else sat(tau_R, tau_max);
    tau_L_act = if T_act > 0 then tau_L_lag else sat(tau_L, tau_max);

    // wheel speeds and friction
    omega_R = (v + b*omega)/r;
    omega_L = (v - b*omega)/r;
    tf_R = c_v*omega_R + c_c*tanh(omega_R/w_c);
    tf_L = c_v*omega_L + c_c*tanh(omega_L/w_c);

    // kinematics (4)-(5)
    der(x) = v*cos(phi);
    der(y) = v*sin(phi);
    der(phi) = omega;

    // S^T-reduced dynamics of (1)-(2), including S^T(Mbar*Sdot + Vbar*S)*z = [m*h*omega^2, -m*h*v*omega]
    m*der(v) = (tau_R_act - tf_R + tau_L_act - tf_L)/r - m*h*omega^2 + F_d;
    I*der(omega) = b*((tau_R_act - tf_R) - (tau_L_act - tf_L))/r + m*h*v*omega + T_d;

    der(theta_R) = omega_R;
    der(theta_L) = omega_L;

    annotation (Documentation(info="<html>
<p>Same plant as the <code>NWMRPlant</code> FMU (see models/README.md). With m = m0 + dm,
I = I0 + dI:</p>
<pre>
  m der(v)     = (tau_R_act - tf_R + tau_L_act - tf_L)/r - m h omega^2 + F_d
  I der(omega) = b ((tau_R_act - tf_R) - (tau_L_act - tf_L))/r + m h v omega + T_d
</pre>
<p>The actuator lag states tau_R_lag, tau_L_lag (start 0) always exist, as in the FMU; for
T_act = 0 their derivative is 0 and tau_*_act = sat(tau_*), so T_act stays an ordinary
parameter (rumoca nevertheless classifies it as structural because it appears in an
if-condition: change it by a modifier, not by a simulation override).</p></html>"));
  end Plant;

  package Examples "Harness models"

    partial model PartialHarness "Plant and the analytic open-loop torque signals"
      parameter Real tau0(unit="N.m") = 0.3 "Mean wheel torque";
      parameter Real tau1(unit="N.m") = 0.2 "Torque oscillation amplitude";
      Plant plant "Robot plant";
      Real tau_R_ref(unit="N.m") = tau0 + tau1*sin(2*time) "Analytic right torque";
      Real tau_L_ref(unit="N.m") = tau0 + tau1*cos(3*time) "Analytic left torque";
    equation
      plant.F_d = 0;
      plant.T_d = 0;
    end PartialHarness;

    model OpenLoopHarness "Plant driven by the continuous analytic torques for 10 s"
      extends PartialHarness;
    equation
      plant.tau_R = tau_R_ref;
      plant.tau_L = tau_L_ref;
      annotation (experiment(StartTime=0, StopTime=10, Interval=0.01, Tolerance=1e-8),
        Documentation(info="<html><p>tau_R = 0.3 + 0.2 sin(2 t), tau_L = 0.3 + 0.2 cos(3 t),
F_d = T_d = 0, default plant parameters, 0..10 s.</p></html>"));
    end OpenLoopHarness;

    model SampledHarness "Same torques, sampled and held every Ts as a fixed-step co-simulation master applies them"
      extends PartialHarness;
      parameter Real Ts(unit="s") = 0.01 "Sampling (communication) period";
      discrete Real tau_R_s(unit="N.m", start=tau0, fixed=true) "Held right torque";
      discrete Real tau_L_s(unit="N.m", start=tau0 + tau1, fixed=true) "Held left torque";
    equation
      when sample(0, Ts) then
        tau_R_s = tau_R_ref;
        tau_L_s = tau_L_ref;
      end when;
      plant.tau_R = tau_R_s;
      plant.tau_L = tau_L_s;
      annotation (experiment(StartTime=0, StopTime=10, Interval=0.01, Tolerance=1e-8),
        Documentation(info="<html><p>Zero-order hold of the OpenLoopHarness torques at
t = k Ts, k = 0, 1, ...: the signal an FMU sees when a master sets the analytic torque at each
communication point and calls doStep(Ts). The start values are the signals at t = 0.</p></html>"));
    end SampledHarness;

    model OpenLoopHarnessLoaded "OpenLoopHarness with payload, friction, actuator lag, saturation, non-zero initial state"
      extends OpenLoopHarness(plant(dm=3.6, dI=0.01, c_v=0.002, c_c=0.01, w_c=0.1,
          T_act=0.02, tau_max=0.45, x0=0.5, y0=-0.2, phi0=0.3, v0=0.1, omega0=-0.2));
      annotation (experiment(StartTime=0, StopTime=10, Interval=0.01, Tolerance=1e-8));
    end OpenLoopHarnessLoaded;

    model SampledHarnessLoaded "SampledHarness with the OpenLoopHarnessLoaded plant parameters"
      extends SampledHarness(plant(dm=3.6, dI=0.01, c_v=0.002, c_c=0.01, w_c=0.1,
          T_act=0.02, tau_max=0.45, x0=0.5, y0=-0.2, phi0=0.3, v0=0.1, omega0=-0.2));
      annotation (experiment(StartTime=0, StopTime=10, Interval=0.01, Tolerance=1e-8));
    end SampledHarnessLoaded;
  end Examples;
end NWMR;
